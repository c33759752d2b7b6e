// x86_vnni fp32 Linear (AVX-512F).
//
// Packed layout (docs/KERNELS.md, "Kernel families"): the n output columns in panels of 32; panel
// p holds columns [32p, 32p + 32) as k rows of 32 floats ([k][32]), the last panel zero-padded.
// Bytes: ceil(n / 32) * 32 * k * 4 (a multiple of 64).
//
// Micro-kernel: kMr rows x 32 columns (2 zmm per row: 2 * kMr accumulators, 2 zmm of weights, the
// a values broadcast from memory). A is read in place. Loops, outer to inner:
//   rows in chunks of up to kMc = 168 (every panel sweeps the chunk's rows of A)
//   panels of 32 columns
//   k in blocks of kKc (kKc x 32 floats of the panel stay in L1 for all row tiles of the chunk)
//   row tiles of kMr (a last tile of fewer rows)
// Partial sums between k blocks live in a stack buffer [kMc][32] (21 KiB); the epilogue runs after the
// last k block: v = sum; v += bias; v *= alpha; v += c (accumulate), the reference's order.
//
// Determinism: every output element is the FMA chain acc = fma(a[i], w[i], acc), i = 0..k-1, from
// 0, then the epilogue — independent of the row tile and range, and the same chain as x86_avx2's
// kernels, so the two families agree bit for bit.
//
// The family also runs on CPUs with AVX-VNNI but no AVX-512 (dispatch.cc): there the same packed
// layout is computed by the AVX2 kernels of avx2_f32.cc (x86_avx2_f32_gemm, panel width 32).
#include <immintrin.h>

#include <algorithm>
#include <cstring>

#include "dvo/kernels/cpu.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// kernels/x86/avx2_f32.cc
void x86_avx2_f32_gemm(const float* packed, int panel_width, int n, int k, const float* bias, const float* a,
                       int lda, float* c, int ldc, float alpha, bool accumulate, int m_begin, int m_end);

namespace {

constexpr int kNr = 32;   // columns of a micro tile (2 zmm)
constexpr int kMr = 14;   // rows of a micro tile: 28 accumulators + 2 weight registers
constexpr int kKc = 256;  // k block: kKc x 32 floats = 32 KiB of the panel
// Rows per chunk (12 tiles): a panel's weights are streamed from L3 once per chunk, so the chunk is
// as tall as the stack buffer allows; measured better than sizing it for A to stay in L2 (K = 3072:
// 42 rows) on the ViT shapes — weight reuse wins over A locality.
constexpr int kMc = 12 * kMr;

std::size_t align64(std::size_t n) { return (n + 63) / 64 * 64; }


struct Epilogue {
  float* c;
  std::ptrdiff_t ldc;
  const float* bias;
  float alpha;
  bool accumulate;
  int ncols;  // 1..32
};

inline __m512 finish(__m512 v, __m512 bias, __m512 alpha) { return _mm512_mul_ps(_mm512_add_ps(v, bias), alpha); }

template <int MR>
inline void tile(const float* __restrict a, std::ptrdiff_t lda, const float* __restrict b, int kc,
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

template <int MR>
inline void tile_rows(int rows, const float* a, std::ptrdiff_t lda, const float* b, int kc, float* part, bool first,
                      const Epilogue* epi) {
  if constexpr (MR > 0) {
    if (rows == MR) {
      tile<MR>(a, lda, b, kc, part, first, epi);
    } else {
      tile_rows<MR - 1>(rows, a, lda, b, kc, part, first, epi);
    }
  }
}

void gemm(const float* packed, int n, int k, const float* bias, const float* a, int lda, float* c, int ldc,
          float alpha, bool accumulate, int m_begin, int m_end) {
  if (m_end <= m_begin || n <= 0) return;
  alignas(64) float part[kMc * kNr];
  // A row stride that is a multiple of 4 KiB (lda = 1024, 2048, 3072 floats) puts a tile's 14 rows
  // of A in one L1 set, more than its ways: measured 1.7x slower at K = 2048 and 3072. Such strides
  // run two 7-row tiles instead (the same FMA chain per element, so the same bits).
  const bool half_tiles = (std::size_t(lda) * sizeof(float)) % 4096 == 0;
  const int mc = kMc;
  const int panels = (n + kNr - 1) / kNr;
  for (int i0 = m_begin; i0 < m_end; i0 += mc) {
    const int i1 = std::min(m_end, i0 + mc);
    for (int p = 0; p < panels; ++p) {
      const int j0 = p * kNr;
      const float* bp = packed + std::size_t(p) * kNr * k;
      Epilogue epi{nullptr, ldc, bias ? bias + j0 : nullptr, alpha, accumulate, std::min(kNr, n - j0)};
      int k0 = 0;
      do {
        const int kc = std::min(kKc, k - k0);
        const bool first = k0 == 0, last = k0 + kc >= k;
        for (int r0 = i0; r0 < i1; r0 += kMr) {
          const int rows = std::min(kMr, i1 - r0);
          epi.c = c + std::ptrdiff_t(r0) * ldc + j0;
          const float* at = a + std::ptrdiff_t(r0) * lda + k0;
          const float* bk = bp + std::ptrdiff_t(k0) * kNr;
          if (half_tiles) {
            const int top = std::min(rows, kMr / 2);
            tile_rows<kMr / 2>(top, at, lda, bk, kc, part + (r0 - i0) * kNr, first, last ? &epi : nullptr);
            if (rows > top) {
              Epilogue e2 = epi;
              e2.c = epi.c + std::ptrdiff_t(top) * ldc;
              tile_rows<kMr / 2>(rows - top, at + std::ptrdiff_t(top) * lda, lda, bk, kc, part + (r0 - i0 + top) * kNr,
                                 first, last ? &e2 : nullptr);
            }
            continue;
          }
          tile_rows<kMr>(rows, at, lda, bk, kc, part + (r0 - i0) * kNr, first, last ? &epi : nullptr);
        }
        k0 += kc;
      } while (k0 < k);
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
  const float* packed = static_cast<const float*>(w.weights);
  if (cpu_features().avx512f) {
    gemm(packed, w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
  } else {  // AVX-VNNI without AVX-512: the same layout through the AVX2 kernels
    x86_avx2_f32_gemm(packed, kNr, w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
  }
}

}  // namespace

extern const LinearImpl kX86VnniLinearF32{f32_bytes, f32_pack, no_scratch, f32_run, f32_view};

}  // namespace dvo::kernels::detail
