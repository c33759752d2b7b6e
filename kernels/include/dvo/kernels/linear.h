// Kernel families and the packed Linear / 3x3-conv interface (XNNPACK style: create = pack the
// weights once, run = no allocation). The runtime builds one PackedLinear per layer when a model
// is opened and calls linear_run per frame; which code runs is decided by the family it was
// packed for and, inside a family, by the CPU's features.
//
// A family is a packed-weight layout plus the kernels that read it (docs/KERNELS.md):
//   reference    portable C++ (kernels/reference/), the ground truth; weights used in place
//   x86_avx2     AVX2 + FMA fp32 / F16C fp16 / vpmaddubsw int8        (kernels/x86/)
//   x86_vnni     AVX-512F fp32 / F16C fp16 / vpdpbusd int8 (AVX-512 VNNI or AVX-VNNI)
//   arm_neon     NEON fp32 / fp16 / int8 without dot product            (kernels/arm/)
//   arm_dotprod  NEON + sdot int8 (+ native fp16 arithmetic when the CPU has it)
#pragma once

#include <cstddef>
#include <cstdint>

namespace dvo::kernels {

enum class Family : uint8_t {
  kReference = 0,
  kX86Avx2 = 1,
  kX86Vnni = 2,
  kArmNeon = 3,
  kArmDotprod = 4,
};
constexpr int kNumFamilies = 5;

const char* family_name(Family f);                 // "reference", "x86_avx2", ...
bool parse_family(const char* name, Family* out);  // inverse of family_name
// True when this build contains the family's kernels and this CPU can run them.
bool family_runs_here(Family f);
// The fastest family that runs here.
Family best_family();

// How a Linear layer's weights are stored.
enum class WeightType : uint8_t {
  kF32 = 0,
  kF16 = 1,  // IEEE half, computed in fp32 (x86: F16C) or natively (Arm fp16 arithmetic)
  kS8 = 2,   // symmetric per-output-channel int8: w[n][k] = scales[n] * q[n][k]
};

// Activations feeding an int8 layer are quantised to int8 per row (token) at run time
// (dynamic, the default) or with one calibrated scale for the whole tensor (static).
struct ActivationQuant {
  float static_scale = 0.0f;  // 0: dynamic per-row scales
};

// A Linear layer ready to run: out[n_out] = in[k] . W[n]^T + bias.
struct PackedLinear {
  Family family = Family::kReference;
  WeightType type = WeightType::kF32;
  int n = 0, k = 0;
  const void* weights = nullptr;     // layout of (family, type); 64-byte aligned
  const float* bias = nullptr;       // [n] fp32, or null
  const float* scales = nullptr;     // [n], kS8 only
  const int32_t* col_sums = nullptr; // [n] sum_k q[n][k], kS8 families that need it (u8 x s8)
  ActivationQuant act;
};

// Bytes pack_linear writes for (family, type, n, k), including any per-family side tables
// (column sums) that pack_linear lays out after the weights.
std::size_t packed_linear_bytes(Family f, WeightType t, int n, int k);

// Packs row-major weights [n][k] (float, uint16_t half bits or int8_t, by `t`) into `out`
// (packed_linear_bytes long, 64-byte aligned) and fills `result` to point into it.
// For kReference the layout is the row-major input itself: pack_linear copies it, but the runtime
// normally points `weights` at the model file instead (zero copy).
void pack_linear(Family f, WeightType t, const void* weights, const float* scales, const float* bias, int n, int k,
                 void* out, PackedLinear* result);

// Points `result` at bytes already laid out by pack_linear for (f, t) — a model file pre-packed
// at conversion time — without copying. False when the family cannot view its layout in place.
bool view_packed_linear(Family f, WeightType t, const void* packed, const float* bias, int n, int k,
                        PackedLinear* result);

// Per-thread scratch bytes linear_run needs for up to `rows` rows at a time (activation
// quantisation, fp16 conversion). 0 for fp32 families that need none.
std::size_t linear_scratch_bytes(const PackedLinear& w, int rows);

// c[m][j] = alpha * (sum_i a[m][i] * W[j][i] + bias[j]) + (accumulate ? c[m][j] : 0)
// for m in [m_begin, m_end), j in [0, n). `scratch` holds linear_scratch_bytes(w, m_end - m_begin).
// Rows are independent: any split of [0, M) gives the same bits.
void linear_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
                int m_begin, int m_end, void* scratch);

// ---- 3x3 / strided convolutions of the DPT head (NHWC, OHWI weights) ----------------------------
struct PackedConv {
  Family family = Family::kReference;
  WeightType type = WeightType::kF32;  // kF32 or kF16
  int out_c = 0, kernel = 0, in_c = 0;
  const void* weights = nullptr;
  const float* bias = nullptr;
};

std::size_t packed_conv_bytes(Family f, WeightType t, int out_c, int kernel, int in_c);
void pack_conv(Family f, WeightType t, const void* weights_ohwi, const float* bias, int out_c, int kernel, int in_c,
               void* out, PackedConv* result);
std::size_t conv_scratch_bytes(const PackedConv& w, int in_w);

struct ConvIo {
  const float* in = nullptr;
  int in_h = 0, in_w = 0;
  float* out = nullptr;
  int out_h = 0, out_w = 0;
  int stride = 1, pad = 0;
  const float* residual = nullptr;  // [out_h][out_w][out_c], added when not null
};
// Output rows [oy_begin, oy_end), same semantics as reference conv2d_nhwc_f32.
void conv2d_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch);

}  // namespace dvo::kernels
