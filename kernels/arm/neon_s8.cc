// arm_neon int8 Linear without the dot-product extension: smull/smlal2 into int16, sadalp into
// int32 (docs/KERNELS.md, "int8"). Also the NEON twin of quantize_row_s8 used by arm_dotprod.
//
// Packed layout (kArmNeonS8Layout, internal/layouts.h): panels of 4 output columns, k in blocks of 16 bytes:
//   weights  [P = ceil(n/4)][B = ceil(k/16)][4 columns][16]  int8, q[p*4 + c][b*16 + i], 0 padded
//   scales   [P*4] float (0 padded), at byte align64(P*B*64)
// Micro-kernel: 3 rows x 4 columns, one int32x4 accumulator per (row, column). Per 16-k block and
// (row, column): smull (8 products, int16) + smlal2 (the other 8, added lane-wise) + sadalp (pairs
// into the int32 accumulator). A lane of the int16 vector holds two products: |a| <= 127 (the
// shared quantisation clamps to +-127) and |w| <= 128, so |sum| <= 2 * 127 * 128 = 32512 < 32767:
// never wraps, and the int32 sums are the exact dot products. At the end, pairwise adds reduce the
// four lanes of each accumulator to one int32 per column.
// Epilogue: the reference's float expression float(acc) * (sa * sw[j]) (+ bias) * alpha (+ c),
// one IEEE operation at a time (-ffp-contract=off), so the outputs equal the reference's bits.
#include <arm_neon.h>

#include <algorithm>
#include <cmath>
#include <cstring>

#include "arm/neon_s8_common.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// quantize_row_s8 with NEON: the same float operations (|x| max, 127/amax, x*inv, round half to
// even, clamp to +-127). FMAXNM/FMINNM return the number when the other operand is NaN, exactly
// like std::fmax/std::fmin; FRINTN is nearbyint under the default rounding mode.
float arm_quantize_row_neon(const float* a, int k, float static_scale, int8_t* q) {
  float scale, inv;
  if (static_scale > 0.0f) {
    scale = static_scale;
    inv = 1.0f / static_scale;
  } else {
    float32x4_t m0 = vdupq_n_f32(0.0f), m1 = vdupq_n_f32(0.0f);
    int i = 0;
    for (; i + 8 <= k; i += 8) {
      m0 = vmaxnmq_f32(m0, vabsq_f32(vld1q_f32(a + i)));
      m1 = vmaxnmq_f32(m1, vabsq_f32(vld1q_f32(a + i + 4)));
    }
    float amax = vmaxnmvq_f32(vmaxnmq_f32(m0, m1));
    for (; i < k; ++i) amax = std::fmax(amax, std::fabs(a[i]));
    scale = amax > 0.0f ? amax / 127.0f : 1.0f;
    inv = amax > 0.0f ? 127.0f / amax : 1.0f;
  }
  const float32x4_t vinv = vdupq_n_f32(inv), lo = vdupq_n_f32(-127.0f), hi = vdupq_n_f32(127.0f);
  int i = 0;
  for (; i + 8 <= k; i += 8) {
    float32x4_t r0 = vrndnq_f32(vmulq_f32(vld1q_f32(a + i), vinv));
    float32x4_t r1 = vrndnq_f32(vmulq_f32(vld1q_f32(a + i + 4), vinv));
    r0 = vminnmq_f32(hi, vmaxnmq_f32(lo, r0));
    r1 = vminnmq_f32(hi, vmaxnmq_f32(lo, r1));
    const int16x8_t h = vcombine_s16(vmovn_s32(vcvtq_s32_f32(r0)), vmovn_s32(vcvtq_s32_f32(r1)));
    vst1_s8(q + i, vmovn_s16(h));
  }
  for (; i < k; ++i) {
    float v = std::nearbyint(a[i] * inv);
    v = std::fmin(127.0f, std::fmax(-127.0f, v));
    q[i] = static_cast<int8_t>(v);
  }
  return scale;
}

// The epilogue of 4 columns [j, j + valid) of one row, shared with dotprod_s8.cc.
void arm_s8_epilogue4(int32x4_t acc, float sa, const float* scales, const float* bias, float alpha,
                      bool accumulate, float* c, int valid) {
  float32x4_t v = vmulq_f32(vcvtq_f32_s32(acc), vmulq_f32(vdupq_n_f32(sa), vld1q_f32(scales)));
  if (valid >= 4) {
    if (bias) v = vaddq_f32(v, vld1q_f32(bias));
    v = vmulq_f32(v, vdupq_n_f32(alpha));
    if (accumulate) v = vaddq_f32(vld1q_f32(c), v);
    vst1q_f32(c, v);
    return;
  }
  float b[4] = {0, 0, 0, 0}, o[4] = {0, 0, 0, 0};
  for (int t = 0; t < valid; ++t) {
    if (bias) b[t] = bias[t];
    o[t] = c[t];
  }
  if (bias) v = vaddq_f32(v, vld1q_f32(b));
  v = vmulq_f32(v, vdupq_n_f32(alpha));
  if (accumulate) v = vaddq_f32(vld1q_f32(o), v);
  vst1q_f32(o, v);
  for (int t = 0; t < valid; ++t) c[t] = o[t];
}

namespace {

constexpr PanelLayout kLayout = kArmNeonS8Layout;
constexpr int kCols = kLayout.nr;  // columns per panel
constexpr int kMr = 3;             // rows per micro-tile (4 spills accumulators: 16 + 4 + 4 + temps > 32)
static_assert(kLayout.kb == 16, "one 16-byte activation load per k block");

int panels(int n) { return ceil_div(n, kCols); }
int kblocks(int k) { return layout_k_blocks(kLayout, k); }
std::size_t act_stride(int k) { return align64(std::size_t(kblocks(k)) * 16); }

std::size_t s8_scratch(const PackedLinear& w, int rows) {
  return std::size_t(rows) * act_stride(w.k) + align64(std::size_t(rows) * sizeof(float));
}

using Args = ArmS8Args;

// The exact int32 sums of MR rows x 4 columns into out[MR * 4] (accumulators only indexed by
// unrolled constant loops, so they stay in registers).
template <int MR>
__attribute__((noinline)) void dot_tile(const Args& r, int row0, int p, int32_t* out) {
  int32x4_t acc[MR * kCols];
#pragma GCC unroll 16
  for (int t = 0; t < MR * kCols; ++t) acc[t] = vdupq_n_s32(0);
  const int8_t* wp = r.w + std::size_t(p) * r.blocks * 64;
  const int8_t* ap = r.qa + std::size_t(row0) * r.qs;
  for (int b = 0; b < r.blocks; ++b) {
    int8x16_t wv[kCols];
#pragma GCC unroll 4
    for (int c = 0; c < kCols; ++c) wv[c] = vld1q_s8(wp + (std::size_t(b) * kCols + c) * 16);
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) {
      const int8x16_t av = vld1q_s8(ap + i * r.qs + std::size_t(b) * 16);
#pragma GCC unroll 4
      for (int c = 0; c < kCols; ++c) {
        int16x8_t prod = vmull_s8(vget_low_s8(av), vget_low_s8(wv[c]));
        prod = vmlal_high_s8(prod, av, wv[c]);
        acc[i * kCols + c] = vpadalq_s16(acc[i * kCols + c], prod);
      }
    }
  }
#pragma GCC unroll 4
  for (int i = 0; i < MR; ++i)
    vst1q_s32(out + 4 * i, vpaddq_s32(vpaddq_s32(acc[i * kCols + 0], acc[i * kCols + 1]),
                                      vpaddq_s32(acc[i * kCols + 2], acc[i * kCols + 3])));
}

template <int MR>
void tile(const Args& r, int row0, int p) {
  int32_t sums[MR * 4];
  dot_tile<MR>(r, row0, p, sums);
  const int j = p * kCols;
  const int valid = std::min(kCols, r.n - j);
  for (int i = 0; i < MR; ++i)
    arm_s8_epilogue4(vld1q_s32(sums + 4 * i), r.sa[row0 + i], r.scales + j, r.bias ? r.bias + j : nullptr, r.alpha,
                     r.accumulate, r.c + std::size_t(row0 + i) * r.ldc + j, valid);
}

void s8_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
            int m_begin, int m_end, void* scratch) {
  if (m_end <= m_begin || w.n <= 0) return;
  const int rows = m_end - m_begin;
  const std::size_t qs = act_stride(w.k);
  int8_t* qa = static_cast<int8_t*>(scratch);
  float* sa = reinterpret_cast<float*>(qa + std::size_t(rows) * qs);
  for (int i = 0; i < rows; ++i) {
    int8_t* q = qa + std::size_t(i) * qs;
    sa[i] = arm_quantize_row_neon(a + std::size_t(m_begin + i) * lda, w.k, w.act.static_scale, q);
    std::memset(q + w.k, 0, qs - w.k);
  }
  Args r{qa, qs, sa, static_cast<const int8_t*>(w.weights), kblocks(w.k), w.scales, w.bias,
         c + std::size_t(m_begin) * ldc, ldc, alpha, accumulate, w.n};
  const int P = panels(w.n);
  for (int p = 0; p < P; ++p) {
    int m = 0;
    for (; m + kMr <= rows; m += kMr) tile<kMr>(r, m, p);
    switch (rows - m) {
      case 2: tile<2>(r, m, p); break;
      case 1: tile<1>(r, m, p); break;
      default: break;
    }
  }
}
static_assert(kMr == 3, "s8_run covers row tails up to 2");

}  // namespace

extern const LinearImpl kArmNeonLinearS8{s8_scratch, s8_run};

}  // namespace dvo::kernels::detail
