// x86_vnni's float ops (float_ops.h) on CPUs with AVX-512F: the attention of avx2_float_ops.cc on
// 512-bit registers (4 query rows x 32 keys score tiles, 4 rows x 64 / 32 channels value tiles,
// masks for the tails); LayerNorm and GELU are the AVX2 ones (LayerNorm must keep the reference's four
// double lanes to stay bit-identical). CPUs with AVX-VNNI but no AVX-512 get the AVX2 table
// (kernels/dispatch.cc).
#include "x86/avx512_intrinsics.h"

#include <cstdint>
#include <cstring>

#include "internal/impl.h"

namespace dvo::kernels::detail {
namespace {

constexpr int kRows = 4;
constexpr int kKeyTile = 32;  // two zmm

// Horizontal sum / max.
inline float hsum(__m512 v) {
  const __m256 h = _mm256_add_ps(_mm512_castps512_ps256(v), _mm512_extractf32x8_ps(v, 1));
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_add_ss(s, _mm_movehdup_ps(s)));
}
inline float hmax(__m512 v) {
  const __m256 h = _mm256_max_ps(_mm512_castps512_ps256(v), _mm512_extractf32x8_ps(v, 1));
  __m128 s = _mm_max_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1));
  s = _mm_max_ps(s, _mm_movehl_ps(s, s));
  return _mm_cvtss_f32(_mm_max_ss(s, _mm_movehdup_ps(s)));
}

__mmask16 first_lanes(int count) { return count >= 16 ? __mmask16(0xffff) : __mmask16((1u << count) - 1); }

// exp(x) for x <= 0: the range reduction and degree-7 polynomial of avx2_float_ops.cc.
inline __m512 exp_nonpositive(__m512 x) {
  x = _mm512_max_ps(x, _mm512_set1_ps(-87.0f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.428606765330187045e-06f), r);
  __m512 p = _mm512_set1_ps(1.0f / 5040.0f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 720.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 120.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 24.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 6.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  const __m512i e = _mm512_slli_epi32(_mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127)), 23);
  return _mm512_mul_ps(p, _mm512_castsi512_ps(e));
}

template <int R>
void score_rows(const float* const* q, const float* kt, int nkp, int hd, float scale, float* s) {
  const __m512 sc = _mm512_set1_ps(scale);
  for (int t = 0; t < nkp; t += kKeyTile) {
    __m512 acc[R][2];
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) acc[r][0] = acc[r][1] = _mm512_setzero_ps();
    const float* kp = kt + t;
    for (int d = 0; d < hd; ++d, kp += nkp) {
      const __m512 k0 = _mm512_loadu_ps(kp), k1 = _mm512_loadu_ps(kp + 16);
#pragma GCC unroll 4
      for (int r = 0; r < R; ++r) {
        const __m512 qv = _mm512_set1_ps(q[r][d]);
        acc[r][0] = _mm512_fmadd_ps(qv, k0, acc[r][0]);
        acc[r][1] = _mm512_fmadd_ps(qv, k1, acc[r][1]);
      }
    }
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      _mm512_storeu_ps(s + std::ptrdiff_t(r) * nkp + t, _mm512_mul_ps(acc[r][0], sc));
      _mm512_storeu_ps(s + std::ptrdiff_t(r) * nkp + t + 16, _mm512_mul_ps(acc[r][1], sc));
    }
  }
}

float softmax_unnormalised(float* s, int n) {
  __m512 mx = _mm512_set1_ps(s[0]);
  int t = 0;
  for (; t + 16 <= n; t += 16) mx = _mm512_max_ps(mx, _mm512_loadu_ps(s + t));
  if (t < n) mx = _mm512_mask_max_ps(mx, first_lanes(n - t), mx, _mm512_maskz_loadu_ps(first_lanes(n - t), s + t));
  const __m512 mv = _mm512_set1_ps(hmax(mx));
  __m512 sum = _mm512_setzero_ps();
  t = 0;
  for (; t + 16 <= n; t += 16) {
    const __m512 e = exp_nonpositive(_mm512_sub_ps(_mm512_loadu_ps(s + t), mv));
    _mm512_storeu_ps(s + t, e);
    sum = _mm512_add_ps(sum, e);
  }
  if (t < n) {
    const __mmask16 m = first_lanes(n - t);
    const __m512 e = exp_nonpositive(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, s + t), mv));
    _mm512_mask_storeu_ps(s + t, m, e);
    sum = _mm512_mask_add_ps(sum, m, sum, e);
  }
  return 1.0f / hsum(sum);
}

// out_r[j0 .. j0 + 16W) = inv_r * sum_t p[r][t] v[t][...]; the last vector masked by `last`.
template <int R, int W>
void weighted_values(const float* p, int nkp, const float* v, int ldv, int n, int j0, const float* inv,
                     float* const* out, __mmask16 last) {
  __m512 acc[R][W];
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w) acc[r][w] = _mm512_setzero_ps();
  const float* vr = v + j0;
  for (int t = 0; t < n; ++t, vr += ldv) {
    __m512 vv[W];
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w) vv[w] = _mm512_maskz_loadu_ps(w == W - 1 ? last : __mmask16(0xffff), vr + 16 * w);
#pragma GCC unroll 4
    for (int r = 0; r < R; ++r) {
      const __m512 pb = _mm512_set1_ps(p[std::ptrdiff_t(r) * nkp + t]);
      #pragma GCC unroll 8
      for (int w = 0; w < W; ++w) acc[r][w] = _mm512_fmadd_ps(pb, vv[w], acc[r][w]);
    }
  }
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r) {
    const __m512 s = _mm512_set1_ps(inv[r]);
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w)
      _mm512_mask_storeu_ps(out[r] + j0 + 16 * w, w == W - 1 ? last : __mmask16(0xffff), _mm512_mul_ps(acc[r][w], s));
  }
}

// Every channel of R rows: 64-channel tiles (16 accumulators of the 32 zmm: each packed V row and
// weight is loaded once per ViT-B head; measured 2.1 against 2.5 ms for 32-channel tiles), then 32,
// then a masked 32- or 16-channel tail.
template <int R>
void weighted_value_rows(const float* s, int nkp, const float* v, int ldv, int n, int hd, const float* inv,
                         float* const* out) {
  int j = 0;
  for (; j + 64 <= hd; j += 64) weighted_values<R, 4>(s, nkp, v, ldv, n, j, inv, out, 0xffff);
  for (; j + 32 <= hd; j += 32) weighted_values<R, 2>(s, nkp, v, ldv, n, j, inv, out, 0xffff);
  if (hd - j > 16) weighted_values<R, 2>(s, nkp, v, ldv, n, j, inv, out, first_lanes(hd - j - 16));
  else if (hd > j) weighted_values<R, 1>(s, nkp, v, ldv, n, j, inv, out, first_lanes(hd - j));
}

#include "internal/attention_driver.inc"

}  // namespace

extern const FloatOps kX86VnniFloatOps = {"x86_vnni",          attention,     attention_scratch_floats,
                                          x86_avx2_layer_norm, x86_avx2_gelu, x86_avx2_pose_refine_rows,
                                          x86_avx2_input_absmax, x86_avx2_quantize_input,
                                          x86_avx2_conv_transpose, x86_avx2_resize_bilinear};

}  // namespace dvo::kernels::detail
