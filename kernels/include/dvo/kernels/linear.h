// Kernel families and the packed Linear / convolution interface (XNNPACK style: create = pack the
// weights once, run = no allocation). The runtime builds one PackedLinear per layer when a model
// is opened and calls linear_run per frame; the kernel is resolved then, once, and stored in the
// packed layer, so a call is one indirect jump.
//
// A family is a packed-weight layout plus the kernels that read it (docs/KERNELS.md). The list of
// families, with each one's CPU check and kernel tables, is one table: kernels/dispatch.cc.
//   reference    portable C++ (kernels/reference/), the ground truth; weights used in place
//   x86_avx2     AVX2 + FMA fp32 / F16C fp16 / vpmaddubsw int8        (kernels/x86/)
//   x86_vnni     AVX-512F fp32 / F16C fp16 / vpdpbusd int8 (AVX-512 VNNI or AVX-VNNI)
//   arm_neon     NEON fp32 / fp16 / int8 without dot product            (kernels/arm/)
//   arm_dotprod  NEON + sdot int8 (+ native fp16 arithmetic when the CPU has it)
//   arm_i8mm     arm_dotprod + smmla int8 (Armv8.6 I8MM: 2x8 by 8x2 int8 matrix products)
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

namespace dvo::kernels {

// The values are the file's `Packing` enum and dvo_kernels - 1 (static_asserts in
// runtime/src/family_enums.h tie the three together).
enum class Family : uint8_t {
  kReference = 0,
  kX86Avx2 = 1,
  kX86Vnni = 2,
  kArmNeon = 3,
  kArmDotprod = 4,
  kArmI8mm = 5,
};
constexpr int kNumFamilies = 6;
constexpr std::array<Family, kNumFamilies> kAllFamilies = {Family::kReference, Family::kX86Avx2, Family::kX86Vnni,
                                                           Family::kArmNeon,   Family::kArmDotprod, Family::kArmI8mm};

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
constexpr int kNumWeightTypes = 3;

// True when family f has kernels of its own for type t in this build (else layers of that type
// run the reference kernels and layout: same results, slower).
bool family_has_linear(Family f, WeightType t);
bool family_has_conv(Family f, WeightType t);

// Activations feeding an int8 layer are quantised to int8 per row (token) at run time
// (dynamic, the default) or with one calibrated scale for the whole tensor (static).
struct ActivationQuant {
  float static_scale = 0.0f;  // 0: dynamic per-row scales
};

struct PackedLinear;
using LinearRunFn = void (*)(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha,
                             bool accumulate, int m_begin, int m_end, void* scratch);
using LinearScratchFn = std::size_t (*)(const PackedLinear& w, int rows);

// A Linear layer ready to run: out[n_out] = in[k] . W[n]^T + bias.
struct PackedLinear {
  Family family = Family::kReference;
  WeightType type = WeightType::kF32;
  int n = 0, k = 0;
  const void* weights = nullptr;     // layout of (family, type); 64-byte aligned
  const float* bias = nullptr;       // [n] fp32, or null
  const float* scales = nullptr;     // [n], kS8 only
  const int32_t* col_sums = nullptr; // [n] sum_k q[n][k], kS8 families that need it (u8 x s8)
  const uint16_t* weight_max_half = nullptr;  // max |w| as half bits, arm_dotprod kF16
  ActivationQuant act;
  // The family's kernel for this layer, resolved by pack_linear / view_packed_linear.
  LinearRunFn run = nullptr;
  LinearScratchFn scratch_bytes = nullptr;
};

// Bytes pack_linear writes for (family, type, n, k), including any per-family side tables
// (scales, column sums) that the layout places after the weights (internal/layout.h).
std::size_t packed_linear_bytes(Family f, WeightType t, int n, int k);

// Packs row-major weights [n][k] (float, uint16_t half bits or int8_t, by `t`) into `out`
// (packed_linear_bytes long, 64-byte aligned) and fills `result` to point into it. A family
// without kernels of its own for `t` packs the reference layout (result->family says which).
// The runtime normally points reference-layout weights at the model file instead (zero copy).
void pack_linear(Family f, WeightType t, const void* weights, const float* scales, const float* bias, int n, int k,
                 void* out, PackedLinear* result);

// Points `result` at bytes already laid out by pack_linear for (f, t) — a model file pre-packed
// at conversion time — without copying. False when f has no kernels of its own for t here.
bool view_packed_linear(Family f, WeightType t, const void* packed, const float* bias, int n, int k,
                        PackedLinear* result);

// Points `result` at a reference-layout layer's row-major weights and (kS8) scales where they
// lie, e.g. in the model file (zero copy).
void view_reference_linear(WeightType t, const void* weights, const float* scales, const float* bias, int n, int k,
                           PackedLinear* result);

// The bytes a model file holds for a layer pre-packed for family f: f's own layout for t, whether
// or not this build has f's kernels (the converter packs for any family on any machine). For a
// type f has no kernels of its own for, the file keeps the reference layout.
std::size_t file_linear_bytes(Family f, WeightType t, int n, int k);
void file_pack_linear(Family f, WeightType t, const void* weights, const float* scales, int n, int k, void* out);
// The inverse of file_pack_linear: row-major weights [n][k] into `weights`, and for kS8 the
// scales [n] into `scales` (may be null).
void unpack_linear(Family f, WeightType t, const void* packed, int n, int k, void* weights, float* scales);

// Per-thread scratch bytes linear_run needs for up to `rows` rows at a time (activation
// quantisation, fp16 conversion). 0 for fp32 families that need none.
inline std::size_t linear_scratch_bytes(const PackedLinear& w, int rows) { return w.scratch_bytes(w, rows); }

// c[m][j] = alpha * (sum_i a[m][i] * W[j][i] + bias[j]) + (accumulate ? c[m][j] : 0)
// for m in [m_begin, m_end), j in [0, n). `scratch` holds linear_scratch_bytes(w, m_end - m_begin).
// Rows are independent: any split of [0, M) gives the same bits.
inline void linear_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha,
                       bool accumulate, int m_begin, int m_end, void* scratch) {
  w.run(w, a, lda, c, ldc, alpha, accumulate, m_begin, m_end, scratch);
}

// ---- 3x3 / strided convolutions of the DPT head (NHWC, OHWI weights) ----------------------------
// out[oy][ox][co] = relu?(sum_taps in . w[co] (+ bias[co]) (+ residual[oy][ox][co])).
// kF32 / kF16 layers read `in`. kS8 layers read the input quantised per tensor, `in_q` =
// q [in_h][in_w][in_c_pad] with real = in_scale * q (quantize_conv_input; a layer that
// quantizes_input makes the same q from `in` itself), and compute
//   v = float(acc) * (in_scale * scales[co]); v += bias[co]; v += residual; relu
// with acc the exact int32 sum over the valid taps: every family gives the same bits.
struct ConvIo {
  const float* in = nullptr;
  int in_h = 0, in_w = 0;
  float* out = nullptr;
  int out_h = 0, out_w = 0;
  int stride = 1, pad = 0;
  const float* residual = nullptr;  // [out_h][out_w][out_c], added when not null
  bool relu = false;                // v < 0 ? 0 : v after the residual (torch.relu: NaN and -0 pass)
  const int8_t* in_q = nullptr;     // kS8 only; unused by a layer that quantizes_input
  float in_scale = 0.0f;
  float in_inv = 1.0f;              // kS8: the quantisation's multiplier (InputScale::inv)
  bool in_nonneg = false;           // kS8: every q >= 0 (a ReLU'd input): kernels may skip sign handling;
                                    // a layer that quantizes_input reads relu(in)
};
// Every family takes pad <= kernel (the DPT head's convolutions: pad = kernel / 2), and maps no
// wider than the in_w that conv_scratch_bytes was given.

struct PackedConv;
using ConvRunFn = void (*)(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch);
using ConvScratchFn = std::size_t (*)(const PackedConv& w, int in_w);

struct PackedConv {
  Family family = Family::kReference;
  WeightType type = WeightType::kF32;
  int out_c = 0, kernel = 0, in_c = 0;
  int in_c_pad = 0;                // channels per pixel of the packed taps (and of ConvIo::in_q)
  const void* weights = nullptr;
  const float* bias = nullptr;
  const float* scales = nullptr;   // [out_c], kS8 only
  const int32_t* col_sums = nullptr;  // [out_c] sum of q over every tap, kS8 families that need it (u8 x s8)
  // kS8: the kernel quantises ConvIo::in itself, a few rows at a time, exactly as
  // quantize_conv_input would (in_inv, relu when in_nonneg): the caller computes only the scale.
  bool quantizes_input = false;
  ConvRunFn run = nullptr;
  ConvScratchFn scratch_bytes = nullptr;
};

std::size_t packed_conv_bytes(Family f, WeightType t, int out_c, int kernel, int in_c);
// weights_ohwi: float, half bits or int8 (kS8: with `scales` [out_c], symmetric per channel).
void pack_conv(Family f, WeightType t, const void* weights_ohwi, const float* scales, const float* bias, int out_c,
               int kernel, int in_c, void* out, PackedConv* result);
// Points `result` at the file's OHWI weights (and kS8 scales) of a reference-layout convolution
// (zero copy).
void view_reference_conv(WeightType t, const void* weights_ohwi, const float* scales, const float* bias, int out_c,
                         int kernel, int in_c, PackedConv* result);
// True when a runtime of family f runs t convolutions from the reference layout (no kernels of its
// own for t): such a layer is viewed in place with view_reference_conv, never copied.
bool conv_reads_reference_layout(Family f, WeightType t);
// Points `result` at bytes laid out by file_pack_conv for (f, t) without copying; false when f
// has no kernels of its own for t here.
bool view_packed_conv(Family f, WeightType t, const void* packed, const float* bias, int out_c, int kernel, int in_c,
                      PackedConv* result);
// Convolutions pre-packed in a model file, as file_pack_linear: f's own layout over the OHWI
// weights, input channels padded to its group. 0 bytes when f keeps t convolutions in the
// reference layout (the file then stores them plain).
std::size_t file_conv_bytes(Family f, WeightType t, int out_c, int kernel, int in_c);
void file_pack_conv(Family f, WeightType t, const void* weights_ohwi, const float* scales, int out_c, int kernel,
                    int in_c, void* out);
// The inverse of file_pack_conv: OHWI weights and, for kS8 and non-null `scales`, the scales.
void unpack_conv(Family f, WeightType t, const void* packed, int out_c, int kernel, int in_c, void* weights_ohwi,
                 float* scales);

// The input of a kS8 convolution, quantised per tensor with the int8 Linear's rule
// (quantize_row_s8 over the whole map): dynamic, scale = amax / 127 and q = clamp(nearbyint(x * inv),
// -127, 127) with inv = 127 / amax (both 1 when amax is 0); or a static (calibrated) scale s,
// inv = 1 / s. With `relu`, x is max(x, 0) first (the ReLU of a residual unit fused into the
// read), and every q >= 0. Channels [in_c, in_c_pad) are zero.
struct InputScale {
  float scale = 1.0f, inv = 1.0f;
};
InputScale dynamic_input_scale(float amax);
// The max of |x| (of max(x, 0) with relu) over elements [begin, end), for a parallel reduction.
float conv_input_absmax(const float* in, std::size_t begin, std::size_t end, bool relu);
// Pixels [begin, end) of in [pixels][in_c] into q [pixels][in_c_pad].
void quantize_conv_input(const float* in, std::size_t begin, std::size_t end, int in_c, int in_c_pad, float inv,
                         bool relu, int8_t* q);
inline std::size_t conv_scratch_bytes(const PackedConv& w, int in_w) { return w.scratch_bytes(w, in_w); }

// Output rows [oy_begin, oy_end), same semantics as reference conv2d_nhwc_f32.
inline void conv2d_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch) {
  w.run(w, io, oy_begin, oy_end, scratch);
}

}  // namespace dvo::kernels
