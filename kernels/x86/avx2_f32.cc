// x86_avx2 fp32 Linear (AVX2 + FMA): the micro-tile of the shared fp32 GEMM driver
// (internal/gemm_f32_driver.h has the blocking and the determinism argument).
//
// Packed layout: kX86Avx2F32Layout (internal/layouts.h), k-major panels of 16 columns; this
// file also runs x86_vnni's 32-column panels on CPUs with AVX-VNNI but no AVX-512.
//
// Micro-tile: 6 rows x 16 columns (12 ymm accumulators, 2 ymm of weights, 1 broadcast of a).
// Rows per chunk kMc = 168: a panel's weights are streamed once per chunk, so the chunk is as
// tall as the stack buffer of partial sums allows (see vnni_f32.cc).
#include <immintrin.h>

#include <algorithm>
#include <cstring>

#include "internal/gemm_f32_driver.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// The AVX2 driver over a panel layout of width 16 (this family) or 32 (x86_vnni's layout, for
// CPUs with AVX-VNNI but without AVX-512): kernels/x86/vnni_f32.cc calls it.
void x86_avx2_f32_gemm(const float* packed, int panel_width, int n, int k, const float* bias, const float* a,
                       int lda, float* c, int ldc, float alpha, bool accumulate, int m_begin, int m_end);

namespace {

using gemm_f32::Epilogue;

inline __m256i tail_mask(int n) {  // lanes [0, n) set, n in [0, 8]
  const __m256i idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), idx);
}

inline __m256 finish(__m256 v, __m256 bias, __m256 alpha) {
  v = _mm256_add_ps(v, bias);
  return _mm256_mul_ps(v, alpha);
}

struct Avx2Tile {
  static constexpr int kNr = 16;   // columns of a micro tile (2 ymm)
  static constexpr int kMr = 6;    // rows of a micro tile
  static constexpr int kKc = 256;  // k block: kKc x 16 floats of a panel = 16 KiB
  static constexpr int kMc = 28 * kMr;
  static int tile_rows(int) { return kMr; }

  template <int MR, int PS>
  static void tile(const float* __restrict a, std::ptrdiff_t lda, const float* __restrict b, int kc,
                   float* __restrict part, bool first, const Epilogue* epi) {
    __m256 c0[MR], c1[MR];
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      if (first) {
        c0[r] = _mm256_setzero_ps();
        c1[r] = _mm256_setzero_ps();
      } else {
        c0[r] = _mm256_load_ps(part + r * kNr);
        c1[r] = _mm256_load_ps(part + r * kNr + 8);
      }
    }
    const float* ar[MR];
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) ar[r] = a + r * lda;
#pragma GCC unroll 4
    for (int i = 0; i < kc; ++i) {
      const __m256 b0 = _mm256_load_ps(b + std::ptrdiff_t(i) * PS);
      const __m256 b1 = _mm256_load_ps(b + std::ptrdiff_t(i) * PS + 8);
#pragma GCC unroll 16
      for (int r = 0; r < MR; ++r) {
        const __m256 av = _mm256_broadcast_ss(ar[r] + i);
        c0[r] = _mm256_fmadd_ps(av, b0, c0[r]);
        c1[r] = _mm256_fmadd_ps(av, b1, c1[r]);
      }
    }
    if (!epi) {
#pragma GCC unroll 16
      for (int r = 0; r < MR; ++r) {
        _mm256_store_ps(part + r * kNr, c0[r]);
        _mm256_store_ps(part + r * kNr + 8, c1[r]);
      }
      return;
    }
    const __m256 alpha = _mm256_set1_ps(epi->alpha);
    if (epi->ncols == kNr) {
      const __m256 bias0 = epi->bias ? _mm256_loadu_ps(epi->bias) : _mm256_setzero_ps();
      const __m256 bias1 = epi->bias ? _mm256_loadu_ps(epi->bias + 8) : _mm256_setzero_ps();
#pragma GCC unroll 16
      for (int r = 0; r < MR; ++r) {
        float* cr = epi->c + r * epi->ldc;
        __m256 v0 = finish(c0[r], bias0, alpha);
        __m256 v1 = finish(c1[r], bias1, alpha);
        if (epi->accumulate) {
          v0 = _mm256_add_ps(v0, _mm256_loadu_ps(cr));
          v1 = _mm256_add_ps(v1, _mm256_loadu_ps(cr + 8));
        }
        _mm256_storeu_ps(cr, v0);
        _mm256_storeu_ps(cr + 8, v1);
      }
      return;
    }
    const __m256i m0 = tail_mask(std::min(epi->ncols, 8));
    const __m256i m1 = tail_mask(std::max(epi->ncols - 8, 0));
    const __m256 bias0 = epi->bias ? _mm256_maskload_ps(epi->bias, m0) : _mm256_setzero_ps();
    const __m256 bias1 = epi->bias ? _mm256_maskload_ps(epi->bias + 8, m1) : _mm256_setzero_ps();
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      float* cr = epi->c + r * epi->ldc;
      __m256 v0 = finish(c0[r], bias0, alpha);
      __m256 v1 = finish(c1[r], bias1, alpha);
      if (epi->accumulate) {
        v0 = _mm256_add_ps(v0, _mm256_maskload_ps(cr, m0));
        v1 = _mm256_add_ps(v1, _mm256_maskload_ps(cr + 8, m1));
      }
      _mm256_maskstore_ps(cr, m0, v0);
      _mm256_maskstore_ps(cr + 8, m1, v1);
    }
  }
};
static_assert(Avx2Tile::kNr == kX86Avx2F32Layout.nr, "the tile is one panel of the layout");

void f32_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void*) {
  gemm_f32::run<Avx2Tile, Avx2Tile::kNr>(static_cast<const float*>(w.weights), w.n, w.k, w.bias, a, lda, c, ldc,
                                         alpha, accumulate, m_begin, m_end);
}

}  // namespace

void x86_avx2_f32_gemm(const float* packed, int panel_width, int n, int k, const float* bias, const float* a,
                       int lda, float* c, int ldc, float alpha, bool accumulate, int m_begin, int m_end) {
  if (panel_width == 32) {
    gemm_f32::run<Avx2Tile, 32>(packed, n, k, bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
  } else {
    gemm_f32::run<Avx2Tile, 16>(packed, n, k, bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
  }
}

extern const LinearImpl kX86Avx2LinearF32{no_linear_scratch, f32_run};

}  // namespace dvo::kernels::detail
