// x86_avx2 fp32 Linear (AVX2 + FMA).
//
// Packed layout (docs/KERNELS.md, "Kernel families"): the n output columns in panels of 16; panel
// p holds columns [16p, 16p + 16) as k rows of 16 floats ([k][16], k-contiguous per panel), the
// last panel zero-padded. Bytes: ceil(n / 16) * 16 * k * 4 (a multiple of 64).
//
// Micro-kernel: 6 rows x 16 columns (12 ymm accumulators, 2 ymm of weights, 1 broadcast of a).
// A is read in place (rows of the token matrix, lda). Loops, outer to inner:
//   rows in chunks of up to kMc = 168 (every panel sweeps the chunk's rows of A)
//   panels of 16 columns
//   k in blocks of kKc (one block of a panel, kKc x 16 floats, stays in L1 for all row tiles)
//   row tiles of 6 (a last tile of 1..5 rows)
// Partial sums between k blocks are kept in a stack buffer [kMc][16]; the epilogue runs once, after
// the last k block: v = sum; v += bias; v *= alpha; v += c (accumulate) — the reference's order.
//
// Determinism: every output element is the FMA chain acc = fma(a[i], w[i], acc) for i = 0..k-1
// from acc = 0 (spilling a partial sum to memory and reloading it is exact), then the epilogue.
// Neither depends on the row tile, the row range or the panel width, so any split of the rows gives
// the same bits, and the x86_vnni kernels (same chain, same epilogue) give the same bits too.
#include <immintrin.h>

#include <algorithm>
#include <cstring>

#include "internal/impl.h"

namespace dvo::kernels::detail {

// The AVX2 driver over a panel layout of width 16 (this family) or 32 (x86_vnni's layout, for
// CPUs with AVX-VNNI but without AVX-512): kernels/x86/vnni_f32.cc calls it.
void x86_avx2_f32_gemm(const float* packed, int panel_width, int n, int k, const float* bias, const float* a,
                       int lda, float* c, int ldc, float alpha, bool accumulate, int m_begin, int m_end);

namespace {

constexpr int kNr = 16;   // columns of a micro tile (2 ymm)
constexpr int kMr = 6;    // rows of a micro tile
constexpr int kKc = 256;  // k block: kKc x 16 floats of a panel = 16 KiB
// Rows per chunk: a panel's weights are streamed once per chunk, so it is as tall as the stack
// buffer allows (see vnni_f32.cc).
constexpr int kMc = 28 * kMr;

std::size_t align64(std::size_t n) { return (n + 63) / 64 * 64; }


struct Epilogue {
  float* c;           // row 0 of the tile, column 0 of the half-panel
  std::ptrdiff_t ldc;
  const float* bias;  // column 0 of the half-panel, or null
  float alpha;
  bool accumulate;
  int ncols;          // 1..16 valid columns
};

inline __m256i tail_mask(int n) {  // lanes [0, n) set, n in [0, 8]
  const __m256i idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), idx);
}

inline __m256 finish(__m256 v, __m256 bias, __m256 alpha) {
  v = _mm256_add_ps(v, bias);
  return _mm256_mul_ps(v, alpha);
}

// One MR x 16 tile over kc steps of k. b: the panel at the block's first k, row stride PS floats.
// part: the tile's partial sums, [MR][16]. epi null: store partial sums; else finish into c.
template <int MR, int PS>
inline void tile(const float* __restrict a, std::ptrdiff_t lda, const float* __restrict b, int kc,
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

template <int PS>
inline void tile_rows(int rows, const float* a, std::ptrdiff_t lda, const float* b, int kc, float* part, bool first,
                      const Epilogue* epi) {
  switch (rows) {
    case 6: tile<6, PS>(a, lda, b, kc, part, first, epi); break;
    case 5: tile<5, PS>(a, lda, b, kc, part, first, epi); break;
    case 4: tile<4, PS>(a, lda, b, kc, part, first, epi); break;
    case 3: tile<3, PS>(a, lda, b, kc, part, first, epi); break;
    case 2: tile<2, PS>(a, lda, b, kc, part, first, epi); break;
    case 1: tile<1, PS>(a, lda, b, kc, part, first, epi); break;
    default: break;
  }
}

// Columns [16h, 16h + 16) of every panel of width PS (h < PS / 16).
template <int PS>
void gemm(const float* packed, int n, int k, const float* bias, const float* a, int lda, float* c, int ldc,
          float alpha, bool accumulate, int m_begin, int m_end) {
  if (m_end <= m_begin || n <= 0) return;
  alignas(64) float part[kMc * kNr];
  const int mc = kMc;
  const int panels = (n + PS - 1) / PS;
  for (int i0 = m_begin; i0 < m_end; i0 += mc) {
    const int i1 = std::min(m_end, i0 + mc);
    for (int p = 0; p < panels; ++p) {
      for (int h = 0; h < PS / kNr; ++h) {
        const int j0 = p * PS + h * kNr;
        if (j0 >= n) break;
        const float* bp = packed + std::size_t(p) * PS * k + h * kNr;
        Epilogue epi{nullptr, ldc, bias ? bias + j0 : nullptr, alpha, accumulate, std::min(kNr, n - j0)};
        int k0 = 0;
        do {
          const int kc = std::min(kKc, k - k0);
          const bool first = k0 == 0, last = k0 + kc >= k;
          for (int r0 = i0; r0 < i1; r0 += kMr) {
            const int rows = std::min(kMr, i1 - r0);
            epi.c = c + std::ptrdiff_t(r0) * ldc + j0;
            tile_rows<PS>(rows, a + std::ptrdiff_t(r0) * lda + k0, lda, bp + std::ptrdiff_t(k0) * PS, kc,
                          part + (r0 - i0) * kNr, first, last ? &epi : nullptr);
          }
          k0 += kc;
        } while (k0 < k);
      }
    }
  }
}

// ---- the table -----------------------------------------------------------------------------------
std::size_t f32_bytes(int n, int k) { return align64(std::size_t((n + kNr - 1) / kNr) * kNr * k * sizeof(float)); }

void f32_view(const void* packed, const float* bias, int, int, PackedLinear* r) {
  r->weights = packed;
  r->bias = bias;
}

void f32_pack(const void* weights, const float*, const float* bias, int n, int k, void* out, PackedLinear* r) {
  const float* w = static_cast<const float*>(weights);
  float* dst = static_cast<float*>(out);
  const int panels = (n + kNr - 1) / kNr;
  for (int p = 0; p < panels; ++p) {
    float* panel = dst + std::size_t(p) * kNr * k;
    for (int j = 0; j < kNr; ++j) {
      const int col = p * kNr + j;
      if (col < n) {
        const float* src = w + std::size_t(col) * k;
        for (int i = 0; i < k; ++i) panel[std::size_t(i) * kNr + j] = src[i];
      } else {
        for (int i = 0; i < k; ++i) panel[std::size_t(i) * kNr + j] = 0.0f;
      }
    }
  }
  f32_view(out, bias, n, k, r);
}

std::size_t no_scratch(const PackedLinear&, int) { return 0; }

void f32_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void*) {
  gemm<kNr>(static_cast<const float*>(w.weights), w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate, m_begin,
            m_end);
}

}  // namespace

void x86_avx2_f32_gemm(const float* packed, int panel_width, int n, int k, const float* bias, const float* a,
                       int lda, float* c, int ldc, float alpha, bool accumulate, int m_begin, int m_end) {
  if (panel_width == 32) {
    gemm<32>(packed, n, k, bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
  } else {
    gemm<16>(packed, n, k, bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
  }
}

extern const LinearImpl kX86Avx2LinearF32{f32_bytes, f32_pack, no_scratch, f32_run, f32_view};

}  // namespace dvo::kernels::detail
