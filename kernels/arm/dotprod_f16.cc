// arm_dotprod fp16 Linear: the widening kernel of neon_f16.cc by default; with DVO_ARM_FP16_ARITH=1
// and a CPU with fp16 arithmetic, native fp16 FMA (FMLA .8h) in short fp16 blocks flushed into fp32
// accumulators (docs/QUANTIZATION.md, "fp16 arithmetic"). Compiled with -march=armv8.2-a+dotprod+fp16, run only after the
// dispatcher saw dotprod; the fp16 instructions only after cpu_features().fp16_arith.
//
// Packed layout: kArmDotprodF16Layout (internal/layouts.h): arm_neon's kF16 panels, then a 64-byte
// side block holding wmax = max |w| over the layer as a half (itself a half value, exact; the rest
// of the block is 0: the whole tensor stays a valid array of halves for the model file's NaN/Inf
// scan). PackedLinear::weight_max_half points at it.
//
// The native path, per call:
//   1. each activation row is scaled by a power of two s_r (exact) chosen from its max |a| and
//      wmax so that every fp16 product is <= 2^14 / kBlock and every fp16 block sum <= 2^14
//      (no overflow, and small rows are lifted out of the fp16 subnormal range), and rounded to
//      fp16 (relative error <= 2^-11 per element);
//   2. a 4 x 16 tile accumulates kBlock = 16 fused fp16 multiply-adds per output in fp16 (8 lanes
//      per instruction, twice the fp32 rate), then widens the block sum into an fp32 accumulator;
//   3. the epilogue multiplies by 1 / s_r (exact), then (+ bias) * alpha (+ c).
// Accuracy cost, documented in docs/KERNELS.md and bounded by the tests: an output differs from
// the exact dot product of the fp16 weights by at most ~(2 + kBlock) * 2^-11 * sum_i |a_i w_i|;
// on random layers the relative L2 error is ~7e-4 (kBlock 8: 5e-4, 32: 9e-4; the fp16 rounding of
// the activations alone is ~1.5e-4), versus ~6e-7 for the widening kernels. Because a whole model
// then misses the fp16 budget, the native path runs only with DVO_ARM_FP16_ARITH=1 (opt-in). FMLAL (fp16 products accumulated in fp32, FEAT_FHM) would avoid the fp16 sums but runs
// at the fp32 FMA rate: no faster than widening, so it is not used.
// A row whose max |a| is not finite sends the whole call to the widening kernel (inf/NaN then
// propagate exactly as in fp32).
#include <arm_neon.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>

#include "dvo/kernels/cpu.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// neon_f16.cc
void arm_f16_widen_run(const uint16_t* w, int n, int k, const float* bias, const float* a, int lda, float* c, int ldc,
                       float alpha, bool accumulate, int m_begin, int m_end);

// Test hook: 0 = by CPU features, 1 = native fp16 (only honoured where the CPU has it), 2 = widen.
std::atomic<int> g_arm_dotprod_f16_path{0};
void arm_dotprod_f16_force_path(int path) { g_arm_dotprod_f16_path.store(path); }

namespace {

constexpr int kPanel = kArmDotprodF16Layout.nr;
constexpr int kMr = 4;
constexpr int kBlock = 16;  // fp16 multiply-adds per output before the fp32 flush

int panels(int n) { return ceil_div(n, kPanel); }
std::size_t act_stride(int k) { return align64(std::size_t((k + 7) / 8 * 8) * sizeof(uint16_t)); }

std::size_t f16_scratch(const PackedLinear& w, int rows) {
  return std::size_t(rows) * act_stride(w.k) + align64(std::size_t(rows) * sizeof(float));
}

// The native fp16 path is opt-in: DVO_ARM_FP16_ARITH=1 in the environment (read once). Over a
// whole model its rounding exceeds the fp16 accuracy budget (measured under qemu neoverse-n1:
// depth AbsRel 1.69e-3 against the fp32 file, budget 1e-3; docs/QUANTIZATION.md), so by default
// fp16 CPUs run the widening kernel, whose outputs equal x86's and arm_neon's to float rounding.
bool native_allowed_by_env() {
  static const bool allowed = [] {
    const char* v = std::getenv("DVO_ARM_FP16_ARITH");
    return v && v[0] == '1';
  }();
  return allowed;
}

bool use_native() {
  const int forced = g_arm_dotprod_f16_path.load(std::memory_order_relaxed);
  if (forced == 2) return false;
  if (forced == 1) return cpu_features().fp16_arith;
  return cpu_features().fp16_arith && native_allowed_by_env();
}

struct Args {
  const __fp16* qa;  // scaled fp16 activations, stride qs halves
  std::size_t qs;
  const float* inv;  // per-row 1 / s_r
  const __fp16* w;
  int k;
  const float* bias;
  float* c;
  int ldc;
  float alpha;
  bool accumulate;
  int n;
};

template <int MR>
inline void flush(float32x4_t* acc32, float16x8_t* acc16) {
#pragma GCC unroll 4
  for (int t = 0; t < MR; ++t) {
    acc32[4 * t + 0] = vaddq_f32(acc32[4 * t + 0], vcvt_f32_f16(vget_low_f16(acc16[2 * t])));
    acc32[4 * t + 1] = vaddq_f32(acc32[4 * t + 1], vcvt_high_f32_f16(acc16[2 * t]));
    acc32[4 * t + 2] = vaddq_f32(acc32[4 * t + 2], vcvt_f32_f16(vget_low_f16(acc16[2 * t + 1])));
    acc32[4 * t + 3] = vaddq_f32(acc32[4 * t + 3], vcvt_high_f32_f16(acc16[2 * t + 1]));
    acc16[2 * t] = acc16[2 * t + 1] = vdupq_n_f16(0);
  }
}

template <int LANE, int MR>
inline void fma_k(float16x8_t* acc16, const float16x8_t* av, const __fp16* wk) {
  const float16x8_t w0 = vld1q_f16(wk), w1 = vld1q_f16(wk + 8);
#pragma GCC unroll 4
  for (int i = 0; i < MR; ++i) {
    acc16[2 * i] = vfmaq_laneq_f16(acc16[2 * i], w0, av[i], LANE);
    acc16[2 * i + 1] = vfmaq_laneq_f16(acc16[2 * i + 1], w1, av[i], LANE);
  }
}

// The fp32 sums of MR rows x 16 columns into out[MR * 16] (accumulators only indexed by unrolled
// constant loops, so they stay in registers).
template <int MR>
__attribute__((noinline)) void dot_tile(const Args& r, int row0, int p, float* out) {
  float32x4_t acc32[MR * 4];
  float16x8_t acc16[MR * 2];
#pragma GCC unroll 16
  for (int t = 0; t < MR * 4; ++t) acc32[t] = vdupq_n_f32(0.0f);
#pragma GCC unroll 8
  for (int t = 0; t < MR * 2; ++t) acc16[t] = vdupq_n_f16(0);
  const __fp16* wp = r.w + std::size_t(p) * r.k * kPanel;
  const __fp16* ap = r.qa + std::size_t(row0) * r.qs;
  int kk = 0, in_block = 0;
  for (; kk + 8 <= r.k; kk += 8) {
    float16x8_t av[MR];
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) av[i] = vld1q_f16(ap + i * r.qs + kk);
    const __fp16* wk = wp + std::size_t(kk) * kPanel;
    fma_k<0, MR>(acc16, av, wk);
    fma_k<1, MR>(acc16, av, wk + 1 * kPanel);
    fma_k<2, MR>(acc16, av, wk + 2 * kPanel);
    fma_k<3, MR>(acc16, av, wk + 3 * kPanel);
    fma_k<4, MR>(acc16, av, wk + 4 * kPanel);
    fma_k<5, MR>(acc16, av, wk + 5 * kPanel);
    fma_k<6, MR>(acc16, av, wk + 6 * kPanel);
    fma_k<7, MR>(acc16, av, wk + 7 * kPanel);
    in_block += 8;
    if (in_block == kBlock) {
      flush<MR>(acc32, acc16);
      in_block = 0;
    }
  }
  // The last k % 8: the open block holds at most kBlock - 8 terms, so 7 more fit without a flush.
  static_assert(kBlock % 8 == 0, "the open block holds <= kBlock - 8 terms here: room for 7 more");
  for (; kk < r.k; ++kk) {
    const __fp16* wk = wp + std::size_t(kk) * kPanel;
    const float16x8_t w0 = vld1q_f16(wk), w1 = vld1q_f16(wk + 8);
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) {
      const __fp16 s = ap[i * r.qs + kk];
      acc16[2 * i] = vfmaq_n_f16(acc16[2 * i], w0, s);
      acc16[2 * i + 1] = vfmaq_n_f16(acc16[2 * i + 1], w1, s);
    }
  }
  flush<MR>(acc32, acc16);
#pragma GCC unroll 16
  for (int t = 0; t < MR * 4; ++t) vst1q_f32(out + 4 * t, acc32[t]);
}

template <int MR>
void tile(const Args& r, int row0, int p) {
  float acc32[MR * 16];
  dot_tile<MR>(r, row0, p, acc32);
  const float32x4_t valpha = vdupq_n_f32(r.alpha);
  for (int v = 0; v < 4; ++v) {
    const int j = p * kPanel + v * 4;
    const int valid = std::min(4, r.n - j);
    if (valid <= 0) break;
    float b[4] = {0, 0, 0, 0};
    if (r.bias)
      for (int t = 0; t < valid; ++t) b[t] = r.bias[j + t];
    const float32x4_t bv = vld1q_f32(b);
    for (int i = 0; i < MR; ++i) {
      float* crow = r.c + std::size_t(row0 + i) * r.ldc + j;
      float32x4_t x = vmulq_f32(vld1q_f32(acc32 + (i * 4 + v) * 4), vdupq_n_f32(r.inv[row0 + i]));
      if (r.bias) x = vaddq_f32(x, bv);
      x = vmulq_f32(x, valpha);
      float o[4] = {0, 0, 0, 0};
      for (int t = 0; t < valid; ++t) o[t] = crow[t];
      if (r.accumulate) x = vaddq_f32(vld1q_f32(o), x);
      vst1q_f32(o, x);
      for (int t = 0; t < valid; ++t) crow[t] = o[t];
    }
  }
}

// Scales and rounds one row to fp16; false when its max |a| is not finite.
bool convert_row(const float* a, int k, float wmax, __fp16* q, float* inv) {
  float32x4_t m = vdupq_n_f32(0.0f);
  int i = 0;
  for (; i + 4 <= k; i += 4) m = vmaxq_f32(m, vabsq_f32(vld1q_f32(a + i)));  // FMAX: NaN propagates
  float amax = vmaxvq_f32(m);
  for (; i < k; ++i) amax = std::isnan(a[i]) ? a[i] : std::max(amax, std::fabs(a[i]));
  if (!std::isfinite(amax)) return false;
  // e: the largest power of two with |block sum| <= amax * wmax * kBlock * 2^e < 2^14 and
  // max |a| * 2^e < 2^15 (the activations themselves stay inside the fp16 range).
  int e = 0;
  if (amax > 0.0f) {
    e = 14 - std::ilogb(amax);
    const float bound = amax * wmax * float(kBlock);
    if (bound > 0.0f) e = std::min(e, 13 - std::ilogb(bound));
    e = std::max(-60, std::min(60, e));
  }
  const float s = std::ldexp(1.0f, e);
  *inv = std::ldexp(1.0f, -e);
  const float32x4_t vs = vdupq_n_f32(s);
  i = 0;
  for (; i + 8 <= k; i += 8) {
    const float16x4_t lo = vcvt_f16_f32(vmulq_f32(vld1q_f32(a + i), vs));
    const float16x8_t h = vcvt_high_f16_f32(lo, vmulq_f32(vld1q_f32(a + i + 4), vs));
    vst1q_f16(q + i, h);
  }
  for (; i < k; ++i) q[i] = static_cast<__fp16>(a[i] * s);
  for (; i < (k + 7) / 8 * 8; ++i) q[i] = static_cast<__fp16>(0.0f);
  return true;
}

void f16_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void* scratch) {
  if (m_end <= m_begin || w.n <= 0) return;
  const uint16_t* half = static_cast<const uint16_t*>(w.weights);
  if (!use_native()) {
    arm_f16_widen_run(half, w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
    return;
  }
  const float wmax = half_to_float(*w.weight_max_half);
  const int rows = m_end - m_begin;
  const std::size_t qs = act_stride(w.k) / sizeof(uint16_t);
  __fp16* qa = static_cast<__fp16*>(scratch);
  float* inv = reinterpret_cast<float*>(static_cast<uint8_t*>(scratch) + std::size_t(rows) * act_stride(w.k));
  for (int i = 0; i < rows; ++i) {
    if (!convert_row(a + std::size_t(m_begin + i) * lda, w.k, wmax, qa + std::size_t(i) * qs, inv + i)) {
      arm_f16_widen_run(half, w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
      return;
    }
  }
  Args r{qa, qs, inv, reinterpret_cast<const __fp16*>(half), w.k, w.bias, c + std::size_t(m_begin) * ldc, ldc,
         alpha, accumulate, w.n};
  const int P = panels(w.n);
  for (int p = 0; p < P; ++p) {
    int m = 0;
    for (; m + kMr <= rows; m += kMr) tile<kMr>(r, m, p);
    switch (rows - m) {
      case 3: tile<3>(r, m, p); break;
      case 2: tile<2>(r, m, p); break;
      case 1: tile<1>(r, m, p); break;
      default: break;
    }
  }
}
static_assert(kMr == 4, "f16_run covers row tails up to 3");

}  // namespace

extern const LinearImpl kArmDotprodLinearF16{f16_scratch, f16_run};

}  // namespace dvo::kernels::detail
