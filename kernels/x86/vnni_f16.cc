// x86_vnni fp16-weight Linear: weights stored as IEEE half, widened with vcvtph2ps zmm (AVX-512F)
// and multiplied in fp32 with FMA (docs/KERNELS.md, "fp16").
//
// Packed layout: kX86VnniF16Layout (internal/layouts.h), the 16-column k-major panels of x86_avx2
// kF16: one k step of a panel is 32 bytes = one vcvtph2ps zmm.
// Micro-kernel: 8 rows x 3 panels (48 columns, 24 zmm accumulators); activations are broadcast
// from the rows in place (no scratch). Every output is accumulated with FMA in k order, then
// (+ bias) * alpha (+ c) as in the reference.
#include "x86/avx512_intrinsics.h"

#include <algorithm>
#include <cstring>

#include "dvo/kernels/cpu.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// kernels/x86/avx2_f16.cc: the same layout with AVX2 registers, for CPUs with AVX-VNNI and no AVX-512.
void x86_avx2_f16_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha,
                      bool accumulate, int m_begin, int m_end, void* scratch);
static_assert(kX86VnniF16Layout.nr == kX86Avx2F16Layout.nr, "x86_avx2's fp16 kernel reads x86_vnni's layout");

namespace {

constexpr int kPanel = kX86VnniF16Layout.nr;
constexpr int kMr = 8;
constexpr int kNv = 3;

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

inline __mmask16 col_mask(int valid) {
  return valid >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << std::max(valid, 0)) - 1);
}

// Accumulators are indexed only by unrolled constant loops (so they stay in registers); the sums
// go to a float block once per tile for the epilogue.
template <int MR, int NV>
inline void dot_tile(const Args& r, int row0, int p0, float* out) {
  __m512 acc[MR * NV];
#pragma GCC unroll 32
  for (int t = 0; t < MR * NV; ++t) acc[t] = _mm512_setzero_ps();
  const std::size_t ps = std::size_t(r.k) * kPanel;
  const uint16_t* wp = r.w + std::size_t(p0) * ps;
  const float* ap = r.a + std::size_t(row0) * r.lda;
  const std::size_t lda = r.lda;
  for (int kk = 0; kk < r.k; ++kk) {
    __m512 w[NV];
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v)
      w[v] = _mm512_cvtph_ps(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(wp + v * ps + std::size_t(kk) * kPanel)));
#pragma GCC unroll 8
    for (int i = 0; i < MR; ++i) {
      const __m512 av = _mm512_set1_ps(ap[i * lda + kk]);
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) acc[i * NV + v] = _mm512_fmadd_ps(av, w[v], acc[i * NV + v]);
    }
  }
#pragma GCC unroll 32
  for (int t = 0; t < MR * NV; ++t) _mm512_store_ps(out + t * 16, acc[t]);
}

template <int MR, int NV>
void tile(const Args& r, int row0, int p0) {
  alignas(64) float acc[MR * NV * 16];
  dot_tile<MR, NV>(r, row0, p0, acc);
  const __m512 valpha = _mm512_set1_ps(r.alpha);
  for (int v = 0; v < NV; ++v) {
    const int j = (p0 + v) * kPanel;
    const __mmask16 mk = col_mask(r.n - j);
    const __m512 b = r.bias ? _mm512_maskz_loadu_ps(mk, r.bias + j) : _mm512_setzero_ps();
    for (int i = 0; i < MR; ++i) {
      float* crow = r.c + std::size_t(row0 + i) * r.ldc + j;
      __m512 x = _mm512_load_ps(acc + (i * NV + v) * 16);
      if (r.bias) x = _mm512_add_ps(x, b);
      x = _mm512_mul_ps(x, valpha);
      if (r.accumulate) x = _mm512_add_ps(_mm512_maskz_loadu_ps(mk, crow), x);
      _mm512_mask_storeu_ps(crow, mk, x);
    }
  }
}

template <int NV>
void rows_sweep(const Args& r, int rows, int p0) {
  int m = 0;
  for (; m + kMr <= rows; m += kMr) tile<kMr, NV>(r, m, p0);
  switch (rows - m) {
    case 7: tile<7, NV>(r, m, p0); break;
    case 6: tile<6, NV>(r, m, p0); break;
    case 5: tile<5, NV>(r, m, p0); break;
    case 4: tile<4, NV>(r, m, p0); break;
    case 3: tile<3, NV>(r, m, p0); break;
    case 2: tile<2, NV>(r, m, p0); break;
    case 1: tile<1, NV>(r, m, p0); break;
    default: break;
  }
}
static_assert(kMr == 8 && kNv == 3, "rows_sweep / f16_run cover tails of these sizes");

void f16_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void* scratch) {
  if (m_end <= m_begin || w.n <= 0) return;
  if (!cpu_features().avx512f) {
    x86_avx2_f16_run(w, a, lda, c, ldc, alpha, accumulate, m_begin, m_end, scratch);
    return;
  }
  Args r{a + std::size_t(m_begin) * lda, lda, static_cast<const uint16_t*>(w.weights), w.k, w.bias,
         c + std::size_t(m_begin) * ldc, ldc, alpha, accumulate, w.n};
  const int rows = m_end - m_begin, P = panels(w.n);
  int p = 0;
  for (; p + kNv <= P; p += kNv) rows_sweep<kNv>(r, rows, p);
  switch (P - p) {
    case 2: rows_sweep<2>(r, rows, p); break;
    case 1: rows_sweep<1>(r, rows, p); break;
    default: break;
  }
}

}  // namespace

extern const LinearImpl kX86VnniLinearF16{no_linear_scratch, f16_run};

}  // namespace dvo::kernels::detail
