// arm_neon fp16-weight Linear: weights stored as IEEE half, widened to fp32 in registers
// (fcvtl / fcvtl2, base ARMv8-A) and multiplied with fp32 FMA (docs/KERNELS.md, "fp16").
//
// Packed layout: kArmNeonF16Layout (internal/layouts.h), k-major panels of 16 columns, [P][k][16]
// half, as x86's.
// Micro-kernel: 4 rows x 16 columns (16 float32x4 accumulators). k in steps of 4: one float32x4
// of each row's activations, then per k the panel's 16 halves widened to four float32x4 and 16
// fmla-by-lane. Every output is accumulated with FMA in k order, then (+ bias) * alpha (+ c) as in
// the reference (tests: within float rounding of the exact dot product).
// arm_dotprod's fp16 kernel (dotprod_f16.cc) uses this one on CPUs without fp16 arithmetic.
#include <arm_neon.h>

#include <algorithm>
#include <cstring>

#include "internal/impl.h"

namespace dvo::kernels::detail {

// Also called by dotprod_f16.cc (same layout, whose side block this kernel ignores).
void arm_f16_widen_run(const uint16_t* w, int n, int k, const float* bias, const float* a, int lda, float* c, int ldc,
                       float alpha, bool accumulate, int m_begin, int m_end);

namespace {

constexpr int kPanel = kArmNeonF16Layout.nr;
static_assert(kArmDotprodF16Layout.nr == kPanel, "arm_dotprod's fp16 panels are these (plus a side block)");
constexpr int kMr = 4;

int panels(int n) { return ceil_div(n, kPanel); }

struct Args {
  const float* a;
  int lda;
  const uint16_t* w;
  int k;
  const float* bias;
  float* c;
  int ldc;
  float alpha;
  bool accumulate;
  int n;
};

inline void widen16(const uint16_t* h, float32x4_t* w) {
  const float16x8_t h0 = vreinterpretq_f16_u16(vld1q_u16(h));
  const float16x8_t h1 = vreinterpretq_f16_u16(vld1q_u16(h + 8));
  w[0] = vcvt_f32_f16(vget_low_f16(h0));
  w[1] = vcvt_high_f32_f16(h0);
  w[2] = vcvt_f32_f16(vget_low_f16(h1));
  w[3] = vcvt_high_f32_f16(h1);
}

template <int LANE, int MR>
inline void fma_k(float32x4_t* acc, const float32x4_t* av, const uint16_t* h) {
  float32x4_t w[4];
  widen16(h, w);
#pragma GCC unroll 4
  for (int i = 0; i < MR; ++i)
#pragma GCC unroll 4
    for (int v = 0; v < 4; ++v) acc[i * 4 + v] = vfmaq_laneq_f32(acc[i * 4 + v], w[v], av[i], LANE);
}

// The sums of MR rows x 16 columns into out[MR * 16] (accumulators only indexed by unrolled
// constant loops, so they stay in registers).
template <int MR>
__attribute__((noinline)) void dot_tile(const Args& r, int row0, int p, float* out) {
  float32x4_t acc[MR * 4];
#pragma GCC unroll 16
  for (int t = 0; t < MR * 4; ++t) acc[t] = vdupq_n_f32(0.0f);
  const uint16_t* wp = r.w + std::size_t(p) * r.k * kPanel;
  const float* ap = r.a + std::size_t(row0) * r.lda;
  const std::size_t lda = r.lda;
  int kk = 0;
  for (; kk + 4 <= r.k; kk += 4) {
    float32x4_t av[MR];
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) av[i] = vld1q_f32(ap + i * lda + kk);
    const uint16_t* h = wp + std::size_t(kk) * kPanel;
    fma_k<0, MR>(acc, av, h);
    fma_k<1, MR>(acc, av, h + kPanel);
    fma_k<2, MR>(acc, av, h + 2 * kPanel);
    fma_k<3, MR>(acc, av, h + 3 * kPanel);
  }
  for (; kk < r.k; ++kk) {
    float32x4_t w[4];
    widen16(wp + std::size_t(kk) * kPanel, w);
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) {
      const float32x4_t s = vdupq_n_f32(ap[i * lda + kk]);
#pragma GCC unroll 4
      for (int v = 0; v < 4; ++v) acc[i * 4 + v] = vfmaq_f32(acc[i * 4 + v], w[v], s);
    }
  }
#pragma GCC unroll 16
  for (int t = 0; t < MR * 4; ++t) vst1q_f32(out + 4 * t, acc[t]);
}

template <int MR>
void tile(const Args& r, int row0, int p) {
  float acc[MR * 16];
  dot_tile<MR>(r, row0, p, acc);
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
      float32x4_t x = vld1q_f32(acc + (i * 4 + v) * 4);
      if (r.bias) x = vaddq_f32(x, bv);
      x = vmulq_f32(x, valpha);
      if (valid == 4) {
        if (r.accumulate) x = vaddq_f32(vld1q_f32(crow), x);
        vst1q_f32(crow, x);
      } else {
        float o[4] = {0, 0, 0, 0};
        for (int t = 0; t < valid; ++t) o[t] = crow[t];
        if (r.accumulate) x = vaddq_f32(vld1q_f32(o), x);
        vst1q_f32(o, x);
        for (int t = 0; t < valid; ++t) crow[t] = o[t];
      }
    }
  }
}

void f16_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void*) {
  arm_f16_widen_run(static_cast<const uint16_t*>(w.weights), w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate,
                    m_begin, m_end);
}

}  // namespace

void arm_f16_widen_run(const uint16_t* w, int n, int k, const float* bias, const float* a, int lda, float* c, int ldc,
                       float alpha, bool accumulate, int m_begin, int m_end) {
  if (m_end <= m_begin || n <= 0) return;
  Args r{a + std::size_t(m_begin) * lda, lda, w, k, bias, c + std::size_t(m_begin) * ldc, ldc, alpha, accumulate, n};
  const int rows = m_end - m_begin, P = panels(n);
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
static_assert(kMr == 4, "arm_f16_widen_run covers row tails up to 3");

extern const LinearImpl kArmNeonLinearF16{no_linear_scratch, f16_run};

}  // namespace dvo::kernels::detail
