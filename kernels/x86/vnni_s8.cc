// x86_vnni int8 Linear: vpdpbusd (u8 x s8 -> s32), AVX-512 VNNI on zmm when the CPU has it,
// else AVX-VNNI on ymm (that kernel is compiled in avx2_s8.cc, see there for why).
//
// Packed layout (kX86VnniS8Layout, internal/layouts.h), one layout for both paths (a file pre-packed for x86_vnni runs
// on either kind of CPU):
//   weights   [P = ceil(n/16)][G = ceil(k/4)][16 columns][4]  int8, q[p*16 + c][g*4 + i], 0 padded
//   col_sums  [P*16] int32  sum_k q[j][k] (0 padded), at byte W = P*G*64 (a multiple of 64)
//   scales    [P*16] float  (0 padded), at byte W + P*64
//
// vpdpbusd multiplies unsigned by signed bytes. Activations are quantised to s8 by the shared
// rule (quantize_row_s8; here a vector twin with the same float operations, tested equal bit for
// bit) and stored as u8 = q + 128; then sum_k (q+128) w = sum_k q w + 128 * col_sums[j], and
// acc - 128 * col_sums[j] is the exact int32 dot product (no saturation anywhere: |acc| <=
// 255*127*k < 2^31 for k < 66000). The epilogue is the reference's float expression
//   float(acc) * (sa * sw[j]) (+ bias[j]) * alpha (+ c)
// one IEEE operation at a time (-ffp-contract=off), so the output equals the reference's bits.
//
// Micro-kernel: kMr rows x kNv panels (kNv * 16 columns) of zmm accumulators; per k-group, kNv
// weight vectors and one 4-byte broadcast per row. All rows of the call are quantised once up
// front (the quantisation is amortised over the whole n), then column tiles sweep row blocks so a
// tile's weights stay in L1/L2 while every row block reads them.
#include "x86/avx512_intrinsics.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>

#include "dvo/kernels/cpu.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// Defined in avx2_s8.cc.
std::size_t x86_s8_act_stride(int k);
void x86_avxvnni_s8_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha,
                        bool accumulate, int m_begin, int m_end, void* scratch);

// Test hook: 0 = by CPU features, 1 = force the AVX-512 (zmm) path, 2 = force AVX-VNNI (ymm); the
// int8 convolutions (vnni_conv.cc) follow it too.
std::atomic<int> g_x86_vnni_s8_path{0};
void x86_vnni_s8_force_path(int path) { g_x86_vnni_s8_path.store(path); }

// ---- activation quantisation (AVX-512): quantize_row_s8 + 128 ------------------------------------
float x86_quantize_row_avx512(const float* a, int k, float static_scale, uint8_t* q) {
  float scale, inv;
  if (static_scale > 0.0f) {
    scale = static_scale;
    inv = 1.0f / static_scale;
  } else {
    __m512 m0 = _mm512_setzero_ps(), m1 = _mm512_setzero_ps();
    int i = 0;
    // max(|x|, m) returns m when |x| is NaN, as std::fmax(m, |x|) does.
    for (; i + 32 <= k; i += 32) {
      m0 = _mm512_max_ps(_mm512_abs_ps(_mm512_loadu_ps(a + i)), m0);
      m1 = _mm512_max_ps(_mm512_abs_ps(_mm512_loadu_ps(a + i + 16)), m1);
    }
    for (; i < k; i += 16) {
      const __mmask16 mk = k - i >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (k - i)) - 1);
      m0 = _mm512_max_ps(_mm512_abs_ps(_mm512_maskz_loadu_ps(mk, a + i)), m0);
    }
    const float amax = _mm512_reduce_max_ps(_mm512_max_ps(m0, m1));
    scale = amax > 0.0f ? amax / 127.0f : 1.0f;
    inv = amax > 0.0f ? 127.0f / amax : 1.0f;
  }
  const __m512 vinv = _mm512_set1_ps(inv), lo = _mm512_set1_ps(-127.0f), hi = _mm512_set1_ps(127.0f);
  const __m512i off = _mm512_set1_epi32(128);
  for (int i = 0; i < k; i += 16) {
    const __mmask16 mk = k - i >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (k - i)) - 1);
    __m512 r = _mm512_roundscale_ps(_mm512_mul_ps(_mm512_maskz_loadu_ps(mk, a + i), vinv),
                                    _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    r = _mm512_min_ps(_mm512_max_ps(r, lo), hi);  // NaN -> -127, as fmin(127, fmax(-127, NaN))
    const __m512i u = _mm512_add_epi32(_mm512_cvtps_epi32(r), off);
    _mm_mask_storeu_epi8(q + i, mk, _mm512_cvtepi32_epi8(u));
  }
  return scale;
}

namespace {

constexpr int kPanel = kX86VnniS8Layout.nr;
constexpr int kMr = 6;  // rows per micro-tile
constexpr int kNv = 4;  // 16-column panels per micro-tile (64 columns)

int kgroups(int k) { return layout_k_blocks(kX86VnniS8Layout, k); }
int panels(int n) { return ceil_div(n, kPanel); }

struct Args {
  const uint8_t* qa;  // quantised rows (u8), stride qs
  std::size_t qs;
  const float* sa;
  const uint8_t* panel;
  std::size_t pstride;  // bytes per panel = G * 64
  int G;
  const int32_t* col_sums;
  const float* scales;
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

// The int32 dot products of MR rows x NV panels over all k-groups, stored to out[MR][NV][16].
// (Accumulators are only indexed by unrolled constant loops so they live in registers; the
// epilogue reads them back from `out`, once per tile.)
template <int MR, int NV>
inline void dot_tile(const Args& r, int row0, int p0, int32_t* out) {
  __m512i acc[MR * NV];
#pragma GCC unroll 32
  for (int t = 0; t < MR * NV; ++t) acc[t] = _mm512_setzero_si512();
  const uint8_t* wp = r.panel + std::size_t(p0) * r.pstride;
  const uint8_t* ap = r.qa + std::size_t(row0) * r.qs;
  const std::size_t qs = r.qs, ps = r.pstride;
  for (int g = 0; g < r.G; ++g) {
    __m512i w[NV];
#pragma GCC unroll 8
    for (int v = 0; v < NV; ++v) w[v] = _mm512_loadu_si512(wp + v * ps + std::size_t(g) * 64);
#pragma GCC unroll 8
    for (int i = 0; i < MR; ++i) {
      int32_t a4;
      std::memcpy(&a4, ap + i * qs + std::size_t(g) * 4, 4);
      const __m512i av = _mm512_set1_epi32(a4);
#pragma GCC unroll 8
      for (int v = 0; v < NV; ++v) acc[i * NV + v] = _mm512_dpbusd_epi32(acc[i * NV + v], av, w[v]);
    }
  }
#pragma GCC unroll 32
  for (int t = 0; t < MR * NV; ++t) _mm512_store_si512(out + t * 16, acc[t]);
}

template <int MR, int NV>
void tile(const Args& r, int row0, int p0) {
  alignas(64) int32_t acc[MR * NV * 16];
  dot_tile<MR, NV>(r, row0, p0, acc);
  const __m512 valpha = _mm512_set1_ps(r.alpha);
  for (int v = 0; v < NV; ++v) {
    const int j = (p0 + v) * kPanel;
    const __mmask16 mk = col_mask(r.n - j);
    const __m512i corr = _mm512_slli_epi32(_mm512_loadu_si512(r.col_sums + j), 7);
    const __m512 sw = _mm512_loadu_ps(r.scales + j);
    const __m512 b = r.bias ? _mm512_maskz_loadu_ps(mk, r.bias + j) : _mm512_setzero_ps();
    for (int i = 0; i < MR; ++i) {
      float* crow = r.c + std::size_t(row0 + i) * r.ldc + j;
      const __m512i d = _mm512_sub_epi32(_mm512_load_si512(acc + (i * NV + v) * 16), corr);
      __m512 x = _mm512_mul_ps(_mm512_cvtepi32_ps(d), _mm512_mul_ps(_mm512_set1_ps(r.sa[row0 + i]), sw));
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
    case 5: tile<5, NV>(r, m, p0); break;
    case 4: tile<4, NV>(r, m, p0); break;
    case 3: tile<3, NV>(r, m, p0); break;
    case 2: tile<2, NV>(r, m, p0); break;
    case 1: tile<1, NV>(r, m, p0); break;
    default: break;
  }
}
static_assert(kMr == 6 && kNv == 4, "rows_sweep / zmm_run cover tails of these sizes");

void zmm_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void* scratch) {
  const int rows = m_end - m_begin;
  const std::size_t qs = x86_s8_act_stride(w.k);
  uint8_t* qa = static_cast<uint8_t*>(scratch);
  float* sa = reinterpret_cast<float*>(qa + std::size_t(rows) * qs);
  for (int i = 0; i < rows; ++i) {
    uint8_t* q = qa + std::size_t(i) * qs;
    sa[i] = x86_quantize_row_avx512(a + std::size_t(m_begin + i) * lda, w.k, w.act.static_scale, q);
    std::memset(q + w.k, 0x80, qs - w.k);  // q = 0 in the k-group padding (weights there are 0)
  }
  Args r;
  r.qa = qa;
  r.qs = qs;
  r.sa = sa;
  r.panel = static_cast<const uint8_t*>(w.weights);
  r.G = kgroups(w.k);
  r.pstride = std::size_t(r.G) * 64;
  r.col_sums = w.col_sums;
  r.scales = w.scales;
  r.bias = w.bias;
  r.c = c + std::size_t(m_begin) * ldc;
  r.ldc = ldc;
  r.alpha = alpha;
  r.accumulate = accumulate;
  r.n = w.n;
  const int P = panels(w.n);
  int p = 0;
  for (; p + kNv <= P; p += kNv) rows_sweep<kNv>(r, rows, p);
  switch (P - p) {
    case 3: rows_sweep<3>(r, rows, p); break;
    case 2: rows_sweep<2>(r, rows, p); break;
    case 1: rows_sweep<1>(r, rows, p); break;
    default: break;
  }
}

}  // namespace

bool x86_vnni_s8_use_zmm() {
  const int forced = g_x86_vnni_s8_path.load(std::memory_order_relaxed);
  if (forced) return forced == 1;
  const CpuFeatures& f = cpu_features();
  return f.avx512f && f.avx512bw && f.avx512vl && f.avx512vnni;
}

namespace {

// ---- table ---------------------------------------------------------------------------------------
std::size_t s8_scratch(const PackedLinear& w, int rows) {
  return std::size_t(rows) * x86_s8_act_stride(w.k) + align64(std::size_t(rows) * sizeof(float));
}

void s8_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
            int m_begin, int m_end, void* scratch) {
  if (m_end <= m_begin || w.n <= 0) return;
  if (x86_vnni_s8_use_zmm())
    zmm_run(w, a, lda, c, ldc, alpha, accumulate, m_begin, m_end, scratch);
  else
    x86_avxvnni_s8_run(w, a, lda, c, ldc, alpha, accumulate, m_begin, m_end, scratch);
}

}  // namespace

extern const LinearImpl kX86VnniLinearS8{s8_scratch, s8_run};

}  // namespace dvo::kernels::detail
