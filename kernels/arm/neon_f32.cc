// arm_neon fp32 Linear (NEON FMA, aarch64; arm_dotprod uses the same table): the micro-tile of the
// shared fp32 GEMM driver (internal/gemm_f32_driver.h has the blocking and the determinism
// argument).
//
// Packed layout: kArmNeonF32Layout (internal/layouts.h), k-major panels of 16 columns.
//
// Micro-tile: 4 rows x 16 columns, 16 float32x4 accumulators. A is read in place: one q register
// holds 4 consecutive k of one row, and fmla-by-element (vfmaq_laneq_f32) applies each lane to the
// 4 weight registers of that k — per 4 k: 4 A loads + 16 weight loads for 64 FMAs (24 registers in
// use). A k tail (k % 4) runs with the a value duplicated (vld1q_dup_f32): the same fused
// multiply-add, so the chain per element is the driver's. Rows per chunk kMc = 96; k blocks of
// kKc = 256 (a multiple of 4: only the last k block has a k tail).
#include "internal/gemm_f32_driver.h"
#include "internal/impl.h"

#if defined(__aarch64__)
#include <arm_neon.h>

#include <algorithm>
#include <cstring>

namespace dvo::kernels::detail {
namespace {

using gemm_f32::Epilogue;

// acc[j] += w[j] * lane L of av, j = 0..3 (one row, 16 columns).
template <int L>
inline void fma_lane(float32x4_t* acc, const float32x4_t* b, float32x4_t av) {
  acc[0] = vfmaq_laneq_f32(acc[0], b[0], av, L);
  acc[1] = vfmaq_laneq_f32(acc[1], b[1], av, L);
  acc[2] = vfmaq_laneq_f32(acc[2], b[2], av, L);
  acc[3] = vfmaq_laneq_f32(acc[3], b[3], av, L);
}

inline void load_b(const float* p, float32x4_t* b) {
  b[0] = vld1q_f32(p);
  b[1] = vld1q_f32(p + 4);
  b[2] = vld1q_f32(p + 8);
  b[3] = vld1q_f32(p + 12);
}

struct NeonTile {
  static constexpr int kNr = 16;
  static constexpr int kMr = 4;
  static constexpr int kKc = 256;
  static constexpr int kMc = 24 * kMr;
  static int tile_rows(int) { return kMr; }

  template <int MR, int PS>
  static void tile(const float* __restrict a, std::ptrdiff_t lda, const float* __restrict b, int kc,
                   float* __restrict part, bool first, const Epilogue* epi) {
    float32x4_t acc[MR][4];
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r)
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) acc[r][j] = first ? vdupq_n_f32(0.0f) : vld1q_f32(part + r * kNr + 4 * j);
    const float* ar[MR];
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) ar[r] = a + r * lda;
    int i = 0;
    for (; i + 4 <= kc; i += 4) {
      float32x4_t av[MR];
#pragma GCC unroll 4
      for (int r = 0; r < MR; ++r) av[r] = vld1q_f32(ar[r] + i);
      float32x4_t bv[4];
      load_b(b + std::ptrdiff_t(i) * kNr, bv);
#pragma GCC unroll 4
      for (int r = 0; r < MR; ++r) fma_lane<0>(acc[r], bv, av[r]);
      load_b(b + std::ptrdiff_t(i + 1) * kNr, bv);
#pragma GCC unroll 4
      for (int r = 0; r < MR; ++r) fma_lane<1>(acc[r], bv, av[r]);
      load_b(b + std::ptrdiff_t(i + 2) * kNr, bv);
#pragma GCC unroll 4
      for (int r = 0; r < MR; ++r) fma_lane<2>(acc[r], bv, av[r]);
      load_b(b + std::ptrdiff_t(i + 3) * kNr, bv);
#pragma GCC unroll 4
      for (int r = 0; r < MR; ++r) fma_lane<3>(acc[r], bv, av[r]);
    }
    for (; i < kc; ++i) {
      float32x4_t bv[4];
      load_b(b + std::ptrdiff_t(i) * kNr, bv);
#pragma GCC unroll 4
      for (int r = 0; r < MR; ++r) {
        const float32x4_t av = vld1q_dup_f32(ar[r] + i);
#pragma GCC unroll 4
        for (int j = 0; j < 4; ++j) acc[r][j] = vfmaq_f32(acc[r][j], bv[j], av);
      }
    }
    if (!epi) {
#pragma GCC unroll 4
      for (int r = 0; r < MR; ++r)
#pragma GCC unroll 4
        for (int j = 0; j < 4; ++j) vst1q_f32(part + r * kNr + 4 * j, acc[r][j]);
      return;
    }
    const float32x4_t alpha = vdupq_n_f32(epi->alpha);
    if (epi->ncols == kNr) {
      float32x4_t bias[4];
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) bias[j] = epi->bias ? vld1q_f32(epi->bias + 4 * j) : vdupq_n_f32(0.0f);
#pragma GCC unroll 4
      for (int r = 0; r < MR; ++r) {
        float* cr = epi->c + r * epi->ldc;
#pragma GCC unroll 4
        for (int j = 0; j < 4; ++j) {
          float32x4_t v = vmulq_f32(vaddq_f32(acc[r][j], bias[j]), alpha);
          if (epi->accumulate) v = vaddq_f32(v, vld1q_f32(cr + 4 * j));
          vst1q_f32(cr + 4 * j, v);
        }
      }
      return;
    }
    // Column tail: through a 16-float buffer, only the valid columns read and written.
    const int nc = epi->ncols;
    float bias_t[kNr] = {0.0f};
    if (epi->bias) std::memcpy(bias_t, epi->bias, nc * sizeof(float));
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) {
      float* cr = epi->c + r * epi->ldc;
      float old[kNr] = {0.0f}, res[kNr];
      if (epi->accumulate) std::memcpy(old, cr, nc * sizeof(float));
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) {
        float32x4_t v = vmulq_f32(vaddq_f32(acc[r][j], vld1q_f32(bias_t + 4 * j)), alpha);
        if (epi->accumulate) v = vaddq_f32(v, vld1q_f32(old + 4 * j));
        vst1q_f32(res + 4 * j, v);
      }
      std::memcpy(cr, res, nc * sizeof(float));
    }
  }
};
static_assert(NeonTile::kNr == kArmNeonF32Layout.nr, "the tile is one panel of the layout");

void f32_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void*) {
  gemm_f32::run<NeonTile, NeonTile::kNr>(static_cast<const float*>(w.weights), w.n, w.k, w.bias, a, lda, c, ldc,
                                         alpha, accumulate, m_begin, m_end);
}

}  // namespace

extern const LinearImpl kArmNeonLinearF32{no_linear_scratch, f32_run};

}  // namespace dvo::kernels::detail

#endif  // __aarch64__
