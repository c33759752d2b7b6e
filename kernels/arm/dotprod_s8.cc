// arm_dotprod int8 Linear: sdot (s8 x s8 -> s32, 4 products per 32-bit lane), no offset needed
// since both operands are signed (docs/KERNELS.md, "int8").
//
// Packed layout (kArmDotprodS8Layout, internal/layouts.h): the 16-column panels of the x86 int8 layout, with k-groups
// padded to a multiple of 4 (16 k) so the kernel always consumes whole 16-byte activation loads:
//   weights  [P = ceil(n/16)][G4 = 4*ceil(k/16)][16 columns][4]  int8, q[p*16 + c][g*4 + i], 0 padded
//   scales   [P*16] float (0 padded), at byte align64(P*G4*64)
// One 64-byte k-group row is four int8x16 vectors of 4 columns x 4 k. Micro-kernel: 4 rows x 16
// columns (16 int32x4 accumulators); per 16 k, one 16-byte activation load per row and, for each
// of its four 4-byte lanes, four weight vectors and 16 sdot-by-lane. The int32 sums are exact
// (|acc| <= 127*128*k); the epilogue is the reference's float expression, so outputs equal the
// reference's bits. Activations are quantised by the NEON twin of quantize_row_s8 (neon_s8.cc).
#include <arm_neon.h>

#include <algorithm>
#include <cstring>

#include "arm/neon_s8_common.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

namespace {

constexpr PanelLayout kLayout = kArmDotprodS8Layout;
constexpr int kPanel = kLayout.nr;
constexpr int kMr = 4;
static_assert(kLayout.kb == 4 && kLayout.k_blocks_multiple == 4, "sdot reads 4-byte groups, 4 groups per step");

int panels(int n) { return ceil_div(n, kPanel); }
int kgroups4(int k) { return layout_k_blocks(kLayout, k); }  // k-groups, padded to a multiple of 4
std::size_t act_stride(int k) { return align64(std::size_t(kgroups4(k)) * 4); }

std::size_t s8_scratch(const PackedLinear& w, int rows) {
  return std::size_t(rows) * act_stride(w.k) + align64(std::size_t(rows) * sizeof(float));
}

using Args = ArmS8Args;

template <int LANE, int MR>
inline void step(int32x4_t* acc, const int8x16_t* av, const int8_t* wg) {
  const int8x16_t w0 = vld1q_s8(wg), w1 = vld1q_s8(wg + 16), w2 = vld1q_s8(wg + 32), w3 = vld1q_s8(wg + 48);
#pragma GCC unroll 4
  for (int i = 0; i < MR; ++i) {
    acc[i * 4 + 0] = vdotq_laneq_s32(acc[i * 4 + 0], w0, av[i], LANE);
    acc[i * 4 + 1] = vdotq_laneq_s32(acc[i * 4 + 1], w1, av[i], LANE);
    acc[i * 4 + 2] = vdotq_laneq_s32(acc[i * 4 + 2], w2, av[i], LANE);
    acc[i * 4 + 3] = vdotq_laneq_s32(acc[i * 4 + 3], w3, av[i], LANE);
  }
}

// The exact int32 sums of MR rows x 16 columns into out[MR * 16] (accumulators only indexed by
// unrolled constant loops, so they stay in registers).
template <int MR>
__attribute__((noinline)) void dot_tile(const Args& r, int row0, int p, int32_t* out) {
  int32x4_t acc[MR * 4];
#pragma GCC unroll 16
  for (int t = 0; t < MR * 4; ++t) acc[t] = vdupq_n_s32(0);
  const int8_t* wp = r.w + std::size_t(p) * r.blocks * 64;
  const int8_t* ap = r.qa + std::size_t(row0) * r.qs;
  for (int g = 0; g < r.blocks; g += 4) {
    int8x16_t av[MR];
#pragma GCC unroll 4
    for (int i = 0; i < MR; ++i) av[i] = vld1q_s8(ap + i * r.qs + std::size_t(g) * 4);
    const int8_t* wg = wp + std::size_t(g) * 64;
    step<0, MR>(acc, av, wg);
    step<1, MR>(acc, av, wg + 64);
    step<2, MR>(acc, av, wg + 128);
    step<3, MR>(acc, av, wg + 192);
  }
#pragma GCC unroll 16
  for (int t = 0; t < MR * 4; ++t) vst1q_s32(out + 4 * t, acc[t]);
}

template <int MR>
void tile(const Args& r, int row0, int p) {
  int32_t sums[MR * 16];
  dot_tile<MR>(r, row0, p, sums);
  for (int v = 0; v < 4; ++v) {
    const int j = p * kPanel + v * 4;
    const int valid = std::min(4, r.n - j);
    if (valid <= 0) break;
    for (int i = 0; i < MR; ++i)
      arm_s8_epilogue4(vld1q_s32(sums + (i * 4 + v) * 4), r.sa[row0 + i], r.scales + j, r.bias ? r.bias + j : nullptr,
                       r.alpha, r.accumulate, r.c + std::size_t(row0 + i) * r.ldc + j, valid);
  }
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
  Args r{qa, qs, sa, static_cast<const int8_t*>(w.weights), kgroups4(w.k), w.scales, w.bias,
         c + std::size_t(m_begin) * ldc, ldc, alpha, accumulate, w.n};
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
static_assert(kMr == 4, "s8_run covers row tails up to 3");

}  // namespace

extern const LinearImpl kArmDotprodLinearS8{s8_scratch, s8_run};

}  // namespace dvo::kernels::detail
