// x86_vnni fp32 Linear (AVX-512F): the micro-tile of the shared fp32 GEMM driver
// (internal/gemm_f32_driver.h has the blocking and the determinism argument). The FMA chain per
// element is x86_avx2's, so the two families agree bit for bit.
//
// Packed layout: kX86VnniF32Layout (internal/layouts.h), k-major panels of 32 columns.
//
// Micro-tile: kMr = 14 rows x 32 columns (2 zmm per row: 28 accumulators, 2 zmm of weights, the a
// values broadcast from memory). Rows per chunk kMc = 168 (12 tiles): a panel's weights are
// streamed from L3 once per chunk, so the chunk is as tall as the stack buffer allows; measured
// better than sizing it for A to stay in L2 (K = 3072: 42 rows) on the ViT shapes — weight reuse
// wins over A locality.
//
// The family also runs on CPUs with AVX-VNNI but no AVX-512 (dispatch.cc): there the same packed
// layout is computed by the AVX2 tile of avx2_f32.cc (x86_avx2_f32_gemm, panel width 32).
#include <immintrin.h>

#include <algorithm>
#include <cstring>

#include "dvo/kernels/cpu.h"
#include "internal/gemm_f32_driver.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// kernels/x86/avx2_f32.cc
void x86_avx2_f32_gemm(const float* packed, int panel_width, int n, int k, const float* bias, const float* a,
                       int lda, float* c, int ldc, float alpha, bool accumulate, int m_begin, int m_end);

namespace {

using gemm_f32::Epilogue;

inline __m512 finish(__m512 v, __m512 bias, __m512 alpha) { return _mm512_mul_ps(_mm512_add_ps(v, bias), alpha); }

struct VnniTile {
  static constexpr int kNr = 32;   // columns of a micro tile (2 zmm)
  static constexpr int kMr = 14;   // rows of a micro tile: 28 accumulators + 2 weight registers
  static constexpr int kKc = 256;  // k block: kKc x 32 floats = 32 KiB of the panel
  static constexpr int kMc = 12 * kMr;
  // A row stride that is a multiple of 4 KiB (lda = 1024, 2048, 3072 floats) puts a tile's 14
  // rows of A in one L1 set, more than its ways: measured 1.7x slower at K = 2048 and 3072. Such
  // strides run 7-row tiles instead (the same FMA chain per element, so the same bits).
  static int tile_rows(int lda) { return (std::size_t(lda) * sizeof(float)) % 4096 == 0 ? kMr / 2 : kMr; }

  template <int MR, int PS>
  static void tile(const float* __restrict a, std::ptrdiff_t lda, const float* __restrict b, int kc,
                   float* __restrict part, bool first, const Epilogue* epi) {
    __m512 c0[MR], c1[MR];
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      if (first) {
        c0[r] = _mm512_setzero_ps();
        c1[r] = _mm512_setzero_ps();
      } else {
        c0[r] = _mm512_load_ps(part + r * kNr);
        c1[r] = _mm512_load_ps(part + r * kNr + 16);
      }
    }
    const float* ar[MR];
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) ar[r] = a + r * lda;
#pragma GCC unroll 4
    for (int i = 0; i < kc; ++i) {
      const __m512 b0 = _mm512_load_ps(b + std::ptrdiff_t(i) * kNr);
      const __m512 b1 = _mm512_load_ps(b + std::ptrdiff_t(i) * kNr + 16);
#pragma GCC unroll 16
      for (int r = 0; r < MR; ++r) {
        const __m512 av = _mm512_set1_ps(ar[r][i]);
        c0[r] = _mm512_fmadd_ps(av, b0, c0[r]);
        c1[r] = _mm512_fmadd_ps(av, b1, c1[r]);
      }
    }
    if (!epi) {
#pragma GCC unroll 16
      for (int r = 0; r < MR; ++r) {
        _mm512_store_ps(part + r * kNr, c0[r]);
        _mm512_store_ps(part + r * kNr + 16, c1[r]);
      }
      return;
    }
    const __m512 alpha = _mm512_set1_ps(epi->alpha);
    const int n0 = std::min(epi->ncols, 16), n1 = std::max(epi->ncols - 16, 0);
    const __mmask16 m0 = n0 == 16 ? __mmask16(0xffff) : __mmask16((1u << n0) - 1);
    const __mmask16 m1 = n1 == 16 ? __mmask16(0xffff) : __mmask16((1u << n1) - 1);
    const __m512 bias0 = epi->bias ? _mm512_maskz_loadu_ps(m0, epi->bias) : _mm512_setzero_ps();
    const __m512 bias1 = epi->bias ? _mm512_maskz_loadu_ps(m1, epi->bias + 16) : _mm512_setzero_ps();
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      float* cr = epi->c + r * epi->ldc;
      __m512 v0 = finish(c0[r], bias0, alpha);
      __m512 v1 = finish(c1[r], bias1, alpha);
      if (epi->accumulate) {
        v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, cr));
        v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, cr + 16));
      }
      _mm512_mask_storeu_ps(cr, m0, v0);
      _mm512_mask_storeu_ps(cr + 16, m1, v1);
    }
  }
};
static_assert(VnniTile::kNr == kX86VnniF32Layout.nr, "the tile is one panel of the layout");

void f32_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void*) {
  const float* packed = static_cast<const float*>(w.weights);
  if (cpu_features().avx512f) {
    gemm_f32::run<VnniTile, VnniTile::kNr>(packed, w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate, m_begin,
                                           m_end);
  } else {  // AVX-VNNI without AVX-512: the same layout through the AVX2 kernels
    x86_avx2_f32_gemm(packed, VnniTile::kNr, w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
  }
}

}  // namespace

extern const LinearImpl kX86VnniLinearF32{no_linear_scratch, f32_run};

}  // namespace dvo::kernels::detail
