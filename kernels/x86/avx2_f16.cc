// x86_avx2 fp16-weight Linear: weights stored as IEEE half, widened with F16C (vcvtph2ps) in
// registers and multiplied in fp32 with FMA (docs/KERNELS.md, "fp16").
//
// Packed layout: kX86Avx2F16Layout (internal/layouts.h), panels of 16 output columns, k-major
// inside a panel: [P = ceil(n/16)][k][16] half, so one k step of a panel is 32 contiguous bytes:
// two vcvtph2ps ymm.
// Micro-kernel: 6 rows x 16 columns (12 ymm accumulators), activations broadcast from the rows as
// they are (no scratch). Each output is sum_i a[i] * w[i] accumulated with FMA in k order, then
// (+ bias) * alpha (+ c) as in the reference; it differs from the reference's fp32 sum only by
// rounding (tests: within a few ulps * k of the exact dot product).
#include <immintrin.h>

#include <algorithm>
#include <cstring>

#include "internal/impl.h"

namespace dvo::kernels::detail {
namespace {

constexpr int kPanel = kX86Avx2F16Layout.nr;
constexpr int kMr = 6;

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

// Accumulators are indexed only by unrolled constant loops (so they stay in registers); the sums
// go to a float block once per tile for the epilogue.
template <int MR>
inline void dot_tile(const Args& r, int row0, int p, float* out) {
  __m256 acc[MR * 2];
#pragma GCC unroll 16
  for (int t = 0; t < MR * 2; ++t) acc[t] = _mm256_setzero_ps();
  const uint16_t* wp = r.w + std::size_t(p) * r.k * kPanel;
  const float* ap = r.a + std::size_t(row0) * r.lda;
  const std::size_t lda = r.lda;
  for (int kk = 0; kk < r.k; ++kk) {
    const __m256 w0 = _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(wp + std::size_t(kk) * kPanel)));
    const __m256 w1 = _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(wp + std::size_t(kk) * kPanel + 8)));
#pragma GCC unroll 8
    for (int i = 0; i < MR; ++i) {
      const __m256 av = _mm256_broadcast_ss(ap + i * lda + kk);
      acc[2 * i] = _mm256_fmadd_ps(av, w0, acc[2 * i]);
      acc[2 * i + 1] = _mm256_fmadd_ps(av, w1, acc[2 * i + 1]);
    }
  }
#pragma GCC unroll 16
  for (int t = 0; t < MR * 2; ++t) _mm256_store_ps(out + t * 8, acc[t]);
}

template <int MR>
void tile(const Args& r, int row0, int p) {
  alignas(32) float acc[MR * 16];
  dot_tile<MR>(r, row0, p, acc);
  const __m256 valpha = _mm256_set1_ps(r.alpha);
  for (int h = 0; h < 2; ++h) {
    const int j = p * kPanel + h * 8;
    const int valid = std::min(8, r.n - j);
    if (valid <= 0) break;
    const __m256i mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(valid), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    const __m256 b = r.bias ? _mm256_maskload_ps(r.bias + j, mask) : _mm256_setzero_ps();
    for (int i = 0; i < MR; ++i) {
      float* crow = r.c + std::size_t(row0 + i) * r.ldc + j;
      __m256 v = _mm256_load_ps(acc + (2 * i + h) * 8);
      if (r.bias) v = _mm256_add_ps(v, b);
      v = _mm256_mul_ps(v, valpha);
      if (r.accumulate) v = _mm256_add_ps(_mm256_maskload_ps(crow, mask), v);
      if (valid == 8)
        _mm256_storeu_ps(crow, v);
      else
        _mm256_maskstore_ps(crow, mask, v);
    }
  }
}

void f16_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void*) {
  if (m_end <= m_begin || w.n <= 0) return;
  Args r{a + std::size_t(m_begin) * lda, lda, static_cast<const uint16_t*>(w.weights), w.k, w.bias,
         c + std::size_t(m_begin) * ldc, ldc, alpha, accumulate, w.n};
  const int rows = m_end - m_begin, P = panels(w.n);
  for (int p = 0; p < P; ++p) {
    int m = 0;
    for (; m + kMr <= rows; m += kMr) tile<kMr>(r, m, p);
    switch (rows - m) {
      case 5: tile<5>(r, m, p); break;
      case 4: tile<4>(r, m, p); break;
      case 3: tile<3>(r, m, p); break;
      case 2: tile<2>(r, m, p); break;
      case 1: tile<1>(r, m, p); break;
      default: break;
    }
  }
}
static_assert(kMr == 6, "f16_run covers row tails up to 5");

}  // namespace

// The same layout as x86_vnni's fp16 (16-column panels): that family runs this kernel on CPUs with
// AVX-VNNI but no AVX-512 (kernels/x86/vnni_f16.cc).
void x86_avx2_f16_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha,
                      bool accumulate, int m_begin, int m_end, void* scratch) {
  f16_run(w, a, lda, c, ldc, alpha, accumulate, m_begin, m_end, scratch);
}

extern const LinearImpl kX86Avx2LinearF16{no_linear_scratch, f16_run};

}  // namespace dvo::kernels::detail
