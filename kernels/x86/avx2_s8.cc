// x86_avx2 int8 Linear (vpmaddubsw / vpmaddwd), plus the AVX-VNNI (ymm, VEX-encoded vpdpbusd)
// kernel that x86_vnni runs on CPUs without AVX-512 (docs/KERNELS.md, "int8").
//
// Packed layout (kX86Avx2S8Layout, internal/layouts.h; x86_vnni's adds column sums): panels of 16
// output columns, k in groups of 4 bytes:
//   weights  [P = ceil(n/16)][G = ceil(k/4)][16 columns][4]  int8   q[p*16 + c][g*4 + i], 0 padded
//   scales   [P*16] float (0 padded), at byte align64(P*G*64)
// One 32-bit lane of a 64-byte row (g) holds 4 consecutive k of one column, which is what
// vpmaddubsw+vpmaddwd and vpdpbusd reduce into one int32 lane.
//
// Exactness (the results equal the reference family's bit for bit):
//   vpmaddubsw multiplies u8 x s8 and adds pairs into int16 with saturation. With u8 activations
//   up to 255 a pair can reach 2*255*127 = 64770 and saturate, so the activations stay signed:
//   both operands are in [-127, 127] (quantize_row_s8 clamps to +-127; the weights are symmetric,
//   the converter never writes -128), and we use the sign trick
//       a*w = |a| * (sign(a) * w):  vpmaddubsw(vpabsb(a), vpsignb(w, a))
//   whose pair sums are at most 2*127*127 = 32258 < 32767: never saturated. vpmaddwd by ones then
//   adds the int16 pairs into exact int32, so each int32 lane is the exact 4-term dot product.
//   (Requires weights in [-127, 127]: vpsignb cannot negate -128.)
//   The epilogue is the reference's float expression float(acc) * (sa * sw[j]) (+ bias) * alpha
//   (+ c), one IEEE operation at a time (this library is built with -ffp-contract=off).
//   Activations are quantised by a vector twin of quantize_row_s8 (same float operations in the
//   same order: |x| max, 127/amax, x*inv, round-half-even, clamp), tested equal to it bit for bit.
#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstring>

#include "internal/impl.h"

namespace dvo::kernels::detail {

// The AVX-VNNI path of x86_vnni (its table lives in vnni_s8.cc).
void x86_avxvnni_s8_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha,
                        bool accumulate, int m_begin, int m_end, void* scratch);
std::size_t x86_s8_act_stride(int k);
// Quantises one row with quantize_row_s8's exact arithmetic (AVX2); xor_mask 0x80 adds 128 (u8).
float x86_quantize_row_avx2(const float* a, int k, float static_scale, uint8_t xor_mask, uint8_t* q);

namespace {

constexpr int kPanel = kX86Avx2S8Layout.nr;
static_assert(kX86VnniS8Layout.nr == kPanel && kX86Avx2S8Layout.kb == 4 && kX86VnniS8Layout.kb == 4,
              "every x86 int8 kernel reads the same 16-column panels of 4-byte k groups");

int kgroups(int k) { return layout_k_blocks(kX86Avx2S8Layout, k); }
int panels(int n) { return ceil_div(n, kPanel); }

// ---- activation quantisation (AVX2) --------------------------------------------------------------
inline void store_bytes8(uint8_t* dst, __m256 r, uint8_t xor_mask) {
  // r holds 8 integral floats in [-127, 127].
  const __m256i i32 = _mm256_cvtps_epi32(r);
  const __m128i lo = _mm256_castsi256_si128(i32), hi = _mm256_extracti128_si256(i32, 1);
  const __m128i i16 = _mm_packs_epi32(lo, hi);
  __m128i i8 = _mm_packs_epi16(i16, i16);
  i8 = _mm_xor_si128(i8, _mm_set1_epi8(static_cast<char>(xor_mask)));
  _mm_storel_epi64(reinterpret_cast<__m128i*>(dst), i8);
}

}  // namespace

float x86_quantize_row_avx2(const float* a, int k, float static_scale, uint8_t xor_mask, uint8_t* q) {
  float scale, inv;
  if (static_scale > 0.0f) {
    scale = static_scale;
    inv = 1.0f / static_scale;
  } else {
    const __m256 abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFFFFFF));
    __m256 m0 = _mm256_setzero_ps(), m1 = _mm256_setzero_ps();
    int i = 0;
    // max(|x|, m): the second operand is returned when |x| is NaN, like std::fmax(m, |x|).
    for (; i + 16 <= k; i += 16) {
      m0 = _mm256_max_ps(_mm256_and_ps(_mm256_loadu_ps(a + i), abs_mask), m0);
      m1 = _mm256_max_ps(_mm256_and_ps(_mm256_loadu_ps(a + i + 8), abs_mask), m1);
    }
    m0 = _mm256_max_ps(m0, m1);
    alignas(32) float lanes[8];
    _mm256_store_ps(lanes, m0);
    float amax = 0.0f;
    for (float v : lanes) amax = std::fmax(amax, v);
    for (; i < k; ++i) amax = std::fmax(amax, std::fabs(a[i]));
    scale = amax > 0.0f ? amax / 127.0f : 1.0f;
    inv = amax > 0.0f ? 127.0f / amax : 1.0f;
  }
  const __m256 vinv = _mm256_set1_ps(inv), lo = _mm256_set1_ps(-127.0f), hi = _mm256_set1_ps(127.0f);
  int i = 0;
  for (; i + 8 <= k; i += 8) {
    __m256 r = _mm256_round_ps(_mm256_mul_ps(_mm256_loadu_ps(a + i), vinv), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    r = _mm256_min_ps(_mm256_max_ps(r, lo), hi);  // NaN -> -127 like fmin(127, fmax(-127, NaN))
    store_bytes8(q + i, r, xor_mask);
  }
  for (; i < k; ++i) {
    float v = std::nearbyint(a[i] * inv);
    v = std::fmin(127.0f, std::fmax(-127.0f, v));
    q[i] = static_cast<uint8_t>(static_cast<int8_t>(v)) ^ xor_mask;
  }
  return scale;
}

// Bytes per quantised activation row in scratch: whole k-groups, 64-byte rows.
std::size_t x86_s8_act_stride(int k) { return align64(std::size_t(kgroups(k)) * 4); }

// ---- the input of an int8 convolution (linear.h, quantize_conv_input) -----------------------------
// The reference's operations lane for lane: max(|x|, m) (relu: max(x, 0) first; the max returns its
// second operand for NaN, as std::fmax ignores NaN), then x * inv, round half to even, clamp.
float x86_avx2_input_absmax(const float* in, std::size_t begin, std::size_t end, bool relu) {
  const __m256 abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFFFFFF)), zero = _mm256_setzero_ps();
  __m256 m0 = zero, m1 = zero;
  std::size_t i = begin;
  for (; i + 16 <= end; i += 16) {
    __m256 a = _mm256_loadu_ps(in + i), b = _mm256_loadu_ps(in + i + 8);
    a = relu ? _mm256_max_ps(a, zero) : _mm256_and_ps(a, abs_mask);
    b = relu ? _mm256_max_ps(b, zero) : _mm256_and_ps(b, abs_mask);
    m0 = _mm256_max_ps(a, m0);
    m1 = _mm256_max_ps(b, m1);
  }
  alignas(32) float lanes[8];
  _mm256_store_ps(lanes, _mm256_max_ps(m0, m1));
  float amax = 0.0f;
  for (float v : lanes) amax = std::fmax(amax, v);
  for (; i < end; ++i) amax = std::fmax(amax, relu ? std::fmax(in[i], 0.0f) : std::fabs(in[i]));
  return amax;
}

void x86_avx2_quantize_input(const float* in, std::size_t begin, std::size_t end, int in_c, int in_c_pad, float inv,
                             bool relu, int8_t* q) {
  const __m256 vinv = _mm256_set1_ps(inv), lo = _mm256_set1_ps(-127.0f), hi = _mm256_set1_ps(127.0f);
  const __m256 zero = _mm256_setzero_ps();
  for (std::size_t p = begin; p < end; ++p) {
    const float* x = in + p * std::size_t(in_c);
    uint8_t* o = reinterpret_cast<uint8_t*>(q + p * std::size_t(in_c_pad));
    int c = 0;
    for (; c + 8 <= in_c; c += 8) {
      __m256 v = _mm256_loadu_ps(x + c);
      if (relu) v = _mm256_max_ps(v, zero);
      __m256 r = _mm256_round_ps(_mm256_mul_ps(v, vinv), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
      r = _mm256_min_ps(_mm256_max_ps(r, lo), hi);  // NaN -> -127, as fmin(127, fmax(-127, NaN))
      store_bytes8(o + c, r, 0);
    }
    for (; c < in_c; ++c) {
      const float v = relu ? std::fmax(x[c], 0.0f) : x[c];
      o[c] = static_cast<uint8_t>(static_cast<int8_t>(std::fmin(127.0f, std::fmax(-127.0f, std::nearbyint(v * inv)))));
    }
    if (in_c_pad > in_c) std::memset(o + in_c, 0, std::size_t(in_c_pad - in_c));
  }
}

namespace {

// ---- shared epilogue (AVX2) ----------------------------------------------------------------------
// 8 columns [j, j + valid) of one row: the reference's exact float expression.
inline void epilogue8(__m256i acc, float sa, const float* scales, const float* bias, float alpha, bool accumulate,
                      float* c, int valid) {
  const __m256 f = _mm256_cvtepi32_ps(acc);
  const __m256 s = _mm256_mul_ps(_mm256_set1_ps(sa), _mm256_loadu_ps(scales));
  __m256 v = _mm256_mul_ps(f, s);
  if (valid >= 8) {
    if (bias) v = _mm256_add_ps(v, _mm256_loadu_ps(bias));
    v = _mm256_mul_ps(v, _mm256_set1_ps(alpha));
    if (accumulate) v = _mm256_add_ps(_mm256_loadu_ps(c), v);
    _mm256_storeu_ps(c, v);
  } else {
    const __m256i mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(valid), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    if (bias) v = _mm256_add_ps(v, _mm256_maskload_ps(bias, mask));
    v = _mm256_mul_ps(v, _mm256_set1_ps(alpha));
    if (accumulate) v = _mm256_add_ps(_mm256_maskload_ps(c, mask), v);
    _mm256_maskstore_ps(c, mask, v);
  }
}

struct RunArgs {
  const uint8_t* qa;       // quantised rows, stride `qs`
  std::size_t qs;
  const float* sa;         // per-row activation scales
  const uint8_t* panel;    // weights
  int G;                   // k-groups
  const int32_t* col_sums; // AVX-VNNI only
  const float* scales;
  const float* bias;
  float* c;
  int ldc;
  float alpha;
  bool accumulate;
  int n;
};

// ---- x86_avx2: vpmaddubsw / vpmaddwd with the sign trick -----------------------------------------
constexpr int kAvx2Mr = 4;

// Accumulators are indexed only by unrolled constant loops (so they stay in registers) and are
// stored to an int32 block once per tile for the epilogue.
template <int MR>
inline void avx2_dot(const RunArgs& r, int row0, int p, int32_t* out) {
  __m256i acc[MR * 2];
#pragma GCC unroll 16
  for (int t = 0; t < MR * 2; ++t) acc[t] = _mm256_setzero_si256();
  const __m256i ones = _mm256_set1_epi16(1);
  const uint8_t* wp = r.panel + std::size_t(p) * r.G * 64;
  const uint8_t* ap = r.qa + std::size_t(row0) * r.qs;
  const std::size_t qs = r.qs;
  for (int g = 0; g < r.G; ++g) {
    const __m256i w0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(wp + std::size_t(g) * 64));
    const __m256i w1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(wp + std::size_t(g) * 64 + 32));
#pragma GCC unroll 8
    for (int i = 0; i < MR; ++i) {
      int32_t a4;
      std::memcpy(&a4, ap + i * qs + std::size_t(g) * 4, 4);
      const __m256i av = _mm256_set1_epi32(a4);
      const __m256i aa = _mm256_abs_epi8(av);
      const __m256i t0 = _mm256_madd_epi16(_mm256_maddubs_epi16(aa, _mm256_sign_epi8(w0, av)), ones);
      const __m256i t1 = _mm256_madd_epi16(_mm256_maddubs_epi16(aa, _mm256_sign_epi8(w1, av)), ones);
      acc[2 * i] = _mm256_add_epi32(acc[2 * i], t0);
      acc[2 * i + 1] = _mm256_add_epi32(acc[2 * i + 1], t1);
    }
  }
#pragma GCC unroll 16
  for (int t = 0; t < MR * 2; ++t) _mm256_store_si256(reinterpret_cast<__m256i*>(out + t * 8), acc[t]);
}

// The epilogue of one tile from its int32 block; `corr` true subtracts 128 * col_sums (u8 inputs).
void tile_epilogue(const RunArgs& r, int row0, int p, int rows, const int32_t* acc, bool corr) {
  for (int h = 0; h < 2; ++h) {
    const int j = p * kPanel + h * 8;
    const int valid = std::min(8, r.n - j);
    if (valid <= 0) break;
    const __m256i cs = corr ? _mm256_slli_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(r.col_sums + j)), 7)
                            : _mm256_setzero_si256();
    for (int i = 0; i < rows; ++i) {
      __m256i d = _mm256_load_si256(reinterpret_cast<const __m256i*>(acc + (2 * i + h) * 8));
      if (corr) d = _mm256_sub_epi32(d, cs);
      epilogue8(d, r.sa[row0 + i], r.scales + j, r.bias ? r.bias + j : nullptr, r.alpha, r.accumulate,
                r.c + std::size_t(row0 + i) * r.ldc + j, valid);
    }
  }
}

template <int MR>
void avx2_tile(const RunArgs& r, int row0, int p) {
  alignas(32) int32_t acc[MR * 16];
  avx2_dot<MR>(r, row0, p, acc);
  tile_epilogue(r, row0, p, MR, acc, false);
}

template <typename Tile>
void sweep(const RunArgs& r, int rows, int mr, Tile tile) {
  const int P = panels(r.n);
  for (int p = 0; p < P; ++p)
    for (int m = 0; m < rows; m += mr) tile(r, m, p, std::min(mr, rows - m));
}

std::size_t scratch_bytes(const PackedLinear& w, int rows) {
  return std::size_t(rows) * x86_s8_act_stride(w.k) + align64(std::size_t(rows) * sizeof(float));
}

// Quantises rows [m_begin, m_end) into scratch; returns the per-row scales' address.
float* quantize_rows(const PackedLinear& w, const float* a, int lda, int m_begin, int m_end, uint8_t xor_mask,
                     void* scratch) {
  const std::size_t qs = x86_s8_act_stride(w.k);
  const int rows = m_end - m_begin;
  uint8_t* qa = static_cast<uint8_t*>(scratch);
  float* sa = reinterpret_cast<float*>(qa + std::size_t(rows) * qs);
  for (int i = 0; i < rows; ++i) {
    uint8_t* q = qa + std::size_t(i) * qs;
    sa[i] = x86_quantize_row_avx2(a + std::size_t(m_begin + i) * lda, w.k, w.act.static_scale, xor_mask, q);
    std::memset(q + w.k, xor_mask, qs - w.k);  // q = 0 in the k-group padding (weights there are 0)
  }
  return sa;
}

void avx2_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
              int m_begin, int m_end, void* scratch) {
  if (m_end <= m_begin || w.n <= 0) return;
  RunArgs r;
  r.sa = quantize_rows(w, a, lda, m_begin, m_end, 0, scratch);
  r.qa = static_cast<const uint8_t*>(scratch);
  r.qs = x86_s8_act_stride(w.k);
  r.panel = static_cast<const uint8_t*>(w.weights);
  r.G = kgroups(w.k);
  r.col_sums = nullptr;
  r.scales = w.scales;
  r.bias = w.bias;
  r.c = c + std::size_t(m_begin) * ldc;
  r.ldc = ldc;
  r.alpha = alpha;
  r.accumulate = accumulate;
  r.n = w.n;
  sweep(r, m_end - m_begin, kAvx2Mr, [](const RunArgs& ra, int m, int p, int mr) {
    switch (mr) {
      case 4: avx2_tile<4>(ra, m, p); break;
      case 3: avx2_tile<3>(ra, m, p); break;
      case 2: avx2_tile<2>(ra, m, p); break;
      default: avx2_tile<1>(ra, m, p); break;
    }
  });
}

// ---- AVX-VNNI (x86_vnni without AVX-512): VEX vpdpbusd on ymm ------------------------------------
// Compiled in this file (AVX2 flags only) so that nothing in it can be EVEX-encoded: an
// AVX-VNNI-only CPU (no AVX-512) must never meet an AVX-512 instruction. u8 activations (q + 128)
// times s8 weights; the +128 is removed with the packed column sums: acc - 128 * col_sums[j].
constexpr int kVnniYmmMr = 6;

template <int MR>
__attribute__((target("avxvnni"))) inline void avxvnni_tile(const RunArgs& r, int row0, int p) {
  __m256i acc[MR * 2];
#pragma GCC unroll 16
  for (int t = 0; t < MR * 2; ++t) acc[t] = _mm256_setzero_si256();
  const uint8_t* wp = r.panel + std::size_t(p) * r.G * 64;
  const uint8_t* ap = r.qa + std::size_t(row0) * r.qs;
  const std::size_t qs = r.qs;
  for (int g = 0; g < r.G; ++g) {
    const __m256i w0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(wp + std::size_t(g) * 64));
    const __m256i w1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(wp + std::size_t(g) * 64 + 32));
#pragma GCC unroll 8
    for (int i = 0; i < MR; ++i) {
      int32_t a4;
      std::memcpy(&a4, ap + i * qs + std::size_t(g) * 4, 4);
      const __m256i av = _mm256_set1_epi32(a4);
      acc[2 * i] = _mm256_dpbusd_avx_epi32(acc[2 * i], av, w0);
      acc[2 * i + 1] = _mm256_dpbusd_avx_epi32(acc[2 * i + 1], av, w1);
    }
  }
  alignas(32) int32_t out[MR * 16];
#pragma GCC unroll 16
  for (int t = 0; t < MR * 2; ++t) _mm256_store_si256(reinterpret_cast<__m256i*>(out + t * 8), acc[t]);
  tile_epilogue(r, row0, p, MR, out, true);
}

__attribute__((target("avxvnni"))) void avxvnni_sweep(const RunArgs& r, int rows) {
  const int P = panels(r.n);
  for (int p = 0; p < P; ++p)
    for (int m = 0; m < rows; m += kVnniYmmMr) {
      switch (std::min(kVnniYmmMr, rows - m)) {
        case 6: avxvnni_tile<6>(r, m, p); break;
        case 5: avxvnni_tile<5>(r, m, p); break;
        case 4: avxvnni_tile<4>(r, m, p); break;
        case 3: avxvnni_tile<3>(r, m, p); break;
        case 2: avxvnni_tile<2>(r, m, p); break;
        default: avxvnni_tile<1>(r, m, p); break;
      }
    }
}

}  // namespace

void x86_avxvnni_s8_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha,
                        bool accumulate, int m_begin, int m_end, void* scratch) {
  if (m_end <= m_begin || w.n <= 0) return;
  RunArgs r;
  r.sa = quantize_rows(w, a, lda, m_begin, m_end, 0x80, scratch);
  r.qa = static_cast<const uint8_t*>(scratch);
  r.qs = x86_s8_act_stride(w.k);
  r.panel = static_cast<const uint8_t*>(w.weights);
  r.G = kgroups(w.k);
  r.col_sums = w.col_sums;
  r.scales = w.scales;
  r.bias = w.bias;
  r.c = c + std::size_t(m_begin) * ldc;
  r.ldc = ldc;
  r.alpha = alpha;
  r.accumulate = accumulate;
  r.n = w.n;
  avxvnni_sweep(r, m_end - m_begin);
}

extern const LinearImpl kX86Avx2LinearS8{scratch_bytes, avx2_run};

}  // namespace dvo::kernels::detail
