// AVX2 + FMA float ops (float_ops.h) for both x86 families: attention, LayerNorm, GELU (the pose
// refinement's rows: avx2_pose_refine.cc).
//
// Attention, per (head, query range): the head's keys are transposed once into scratch
// (kt[d][t], keys padded to a multiple of 16 with zeros) so that scores are a register-tiled
// broadcast-FMA product (4 query rows x 16 keys per tile), like a GEMM microkernel; softmax keeps
// the unnormalised exponentials and scales the output row by 1 / sum at the end; the weighted sum
// of values is tiled 4 rows x 16 channels. A row's bits depend only on its own query, so any
// split of the rows across threads gives identical results.
#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>

#include "internal/impl.h"
#include "reference/common.h"

namespace dvo::kernels::detail {
namespace {

constexpr int kRows = 4;     // query rows per tile
constexpr int kKeyTile = 16; // keys per score tile (two ymm)

// exp(x) for x <= 0 (softmax arguments after the row maximum is subtracted; GELU's -x^2).
// x = n ln2 + r with |r| <= ln2 / 2 (ln2 split in two so n ln2 is exact), exp(r) by its degree-7
// Taylor polynomial (truncation 5e-9 relative), times 2^n built in the exponent bits. Arguments
// below -87 give exp(-87) ~ 1.6e-38 instead of a smaller number or a denormal: against the row
// maximum's exp(0) = 1 the difference is invisible.
inline __m256 exp_nonpositive(__m256 x) {
  x = _mm256_max_ps(x, _mm256_set1_ps(-87.0f));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693145751953125f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(1.428606765330187045e-06f), r);
  __m256 p = _mm256_set1_ps(1.0f / 5040.0f);
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 720.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 120.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 24.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 6.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(0.5f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f));
  const __m256i e = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(p, _mm256_castsi256_ps(e));
}

inline float hsum(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}

inline float hmax(__m256 v) {
  __m128 s = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_max_ps(s, _mm_movehl_ps(s, s));
  s = _mm_max_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}

// Lane mask for the first `count` (0..8) lanes.
inline __m256i lane_mask(int count) {
  const __m256i idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(count), idx);
}

// s[r][t] = scale * <q_r, k_t> for R rows and all nkp (padded) keys.
template <int R>
void score_rows(const float* const* q, const float* kt, int nkp, int hd, float scale, float* s) {
  const __m256 sc = _mm256_set1_ps(scale);
  for (int t = 0; t < nkp; t += kKeyTile) {
    __m256 acc[R][2];
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) acc[r][0] = acc[r][1] = _mm256_setzero_ps();
    const float* kp = kt + t;
    for (int d = 0; d < hd; ++d, kp += nkp) {
      const __m256 k0 = _mm256_loadu_ps(kp), k1 = _mm256_loadu_ps(kp + 8);
#pragma GCC unroll 4
      for (int r = 0; r < R; ++r) {
        const __m256 qv = _mm256_broadcast_ss(q[r] + d);
        acc[r][0] = _mm256_fmadd_ps(qv, k0, acc[r][0]);
        acc[r][1] = _mm256_fmadd_ps(qv, k1, acc[r][1]);
      }
    }
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      _mm256_storeu_ps(s + std::ptrdiff_t(r) * nkp + t, _mm256_mul_ps(acc[r][0], sc));
      _mm256_storeu_ps(s + std::ptrdiff_t(r) * nkp + t + 8, _mm256_mul_ps(acc[r][1], sc));
    }
  }
}

// Row r of s (n valid scores) becomes exp(s - max); returns 1 / sum.
float softmax_unnormalised(float* s, int n) {
  __m256 mx = _mm256_set1_ps(s[0]);
  int t = 0;
  for (; t + 8 <= n; t += 8) mx = _mm256_max_ps(mx, _mm256_loadu_ps(s + t));
  float m = hmax(mx);
  for (; t < n; ++t) m = s[t] > m ? s[t] : m;
  const __m256 mv = _mm256_set1_ps(m);
  __m256 sum = _mm256_setzero_ps();
  t = 0;
  for (; t + 8 <= n; t += 8) {
    const __m256 e = exp_nonpositive(_mm256_sub_ps(_mm256_loadu_ps(s + t), mv));
    _mm256_storeu_ps(s + t, e);
    sum = _mm256_add_ps(sum, e);
  }
  if (t < n) {
    const __m256i mask = lane_mask(n - t);
    const __m256 e = exp_nonpositive(_mm256_sub_ps(_mm256_maskload_ps(s + t, mask), mv));
    _mm256_maskstore_ps(s + t, mask, e);
    sum = _mm256_add_ps(sum, _mm256_and_ps(e, _mm256_castsi256_ps(mask)));
  }
  return 1.0f / hsum(sum);
}

// out_r[j] = inv_r * sum_t p[r][t] v[t][j] for channels [j0, j0 + W * 8) (W vectors) or, with a
// mask, the last partial vector.
template <int R, int W>
void weighted_values(const float* p, int nkp, const float* v, int ldv, int n, int j0, const float* inv,
                     float* const* out, __m256i tail_mask, bool masked) {
  __m256 acc[R][W];
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w) acc[r][w] = _mm256_setzero_ps();
  const float* vr = v + j0;
  for (int t = 0; t < n; ++t, vr += ldv) {
    __m256 vv[W];
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w) vv[w] = masked ? _mm256_maskload_ps(vr + 8 * w, tail_mask) : _mm256_loadu_ps(vr + 8 * w);
#pragma GCC unroll 4
    for (int r = 0; r < R; ++r) {
      const __m256 pb = _mm256_broadcast_ss(p + std::ptrdiff_t(r) * nkp + t);
      #pragma GCC unroll 8
      for (int w = 0; w < W; ++w) acc[r][w] = _mm256_fmadd_ps(pb, vv[w], acc[r][w]);
    }
  }
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r) {
    const __m256 s = _mm256_set1_ps(inv[r]);
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w) {
      const __m256 o = _mm256_mul_ps(acc[r][w], s);
      if (masked) _mm256_maskstore_ps(out[r] + j0 + 8 * w, tail_mask, o);
      else _mm256_storeu_ps(out[r] + j0 + 8 * w, o);
    }
  }
}

// Every channel of R rows: 16-channel tiles, then 8, then a masked tail.
template <int R>
void weighted_value_rows(const float* s, int nkp, const float* v, int ldv, int n, int hd, const float* inv,
                         float* const* out) {
  const __m256i none = _mm256_setzero_si256();
  int j = 0;
  for (; j + 16 <= hd; j += 16) weighted_values<R, 2>(s, nkp, v, ldv, n, j, inv, out, none, false);
  for (; j + 8 <= hd; j += 8) weighted_values<R, 1>(s, nkp, v, ldv, n, j, inv, out, none, false);
  if (j < hd) weighted_values<R, 1>(s, nkp, v, ldv, n, j, inv, out, lane_mask(hd - j), true);
}

#include "internal/attention_driver.inc"

}  // namespace

// The reference's arithmetic exactly (4 double partial sums, lane l taking elements i = l mod 4,
// the tail into lane 0; the normalisation in double), four lanes per __m256d: bit-identical.
// Also x86_vnni's (8 double lanes would sum in another order).
void x86_avx2_layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float eps, float* y, int ldy,
                int dim, int row_begin, int row_end) {
  if (dim <= 0) return;
  const int d4 = dim & ~3;
  for (int r = row_begin; r < row_end; ++r) {
    const float* xr = x + std::ptrdiff_t(r) * ldx;
    float* yr = y + std::ptrdiff_t(r) * ldy;
    __m256d s = _mm256_setzero_pd();
    for (int i = 0; i < d4; i += 4) s = _mm256_add_pd(s, _mm256_cvtps_pd(_mm_loadu_ps(xr + i)));
    alignas(32) double sl[4];
    _mm256_store_pd(sl, s);
    for (int i = d4; i < dim; ++i) sl[0] += xr[i];
    const double mean = ((sl[0] + sl[1]) + (sl[2] + sl[3])) / dim;
    const __m256d mv = _mm256_set1_pd(mean);
    __m256d q = _mm256_setzero_pd();
    for (int i = 0; i < d4; i += 4) {
      const __m256d dv = _mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(xr + i)), mv);
      q = _mm256_add_pd(q, _mm256_mul_pd(dv, dv));
    }
    alignas(32) double ql[4];
    _mm256_store_pd(ql, q);
    for (int i = d4; i < dim; ++i) {
      const double dd = xr[i] - mean;
      ql[0] += dd * dd;
    }
    const double var = ((ql[0] + ql[1]) + (ql[2] + ql[3])) / dim;
    const double rstd = 1.0 / std::sqrt(var + static_cast<double>(eps));
    const __m256d rv = _mm256_set1_pd(rstd);
    int j = 0;
    for (; j < d4; j += 4) {
      __m256d v = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(xr + j)), mv), rv);
      if (gamma) v = _mm256_mul_pd(v, _mm256_cvtps_pd(_mm_loadu_ps(gamma + j)));
      if (beta) v = _mm256_add_pd(v, _mm256_cvtps_pd(_mm_loadu_ps(beta + j)));
      _mm_storeu_ps(yr + j, _mm256_cvtpd_ps(v));
    }
    for (; j < dim; ++j) {
      double v = (xr[j] - mean) * rstd;
      if (gamma) v *= gamma[j];
      if (beta) v += beta[j];
      yr[j] = static_cast<float>(v);
    }
  }
}

namespace {

// gelu(x) = x/2 (1 + erf(x / sqrt 2)); erf(a) = 1 - t P(t) exp(-a^2), t = 1 / (1 + p a) for a >= 0
// (Abramowitz & Stegun 7.1.26, |error| <= 1.5e-7), odd symmetry for a < 0.
inline __m256 gelu8(__m256 x) {
  const __m256 sign_bit = _mm256_set1_ps(-0.0f);
  const __m256 a = _mm256_mul_ps(x, _mm256_set1_ps(0.70710678118654752f));
  const __m256 abs_a = _mm256_andnot_ps(sign_bit, a);
  const __m256 t = _mm256_div_ps(_mm256_set1_ps(1.0f), _mm256_fmadd_ps(_mm256_set1_ps(0.3275911f), abs_a, _mm256_set1_ps(1.0f)));
  __m256 p = _mm256_set1_ps(1.061405429f);
  p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(-1.453152027f));
  p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(1.421413741f));
  p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(-0.284496736f));
  p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(0.254829592f));
  p = _mm256_mul_ps(p, t);
  const __m256 e = exp_nonpositive(_mm256_mul_ps(_mm256_xor_ps(abs_a, sign_bit), abs_a));
  const __m256 erf_abs = _mm256_fnmadd_ps(p, e, _mm256_set1_ps(1.0f));
  const __m256 erf = _mm256_or_ps(erf_abs, _mm256_and_ps(a, sign_bit));
  return _mm256_mul_ps(_mm256_mul_ps(x, _mm256_set1_ps(0.5f)), _mm256_add_ps(_mm256_set1_ps(1.0f), erf));
}

// Pixels [0, P) of one output row that read the same tap, channels co (and co + 1 when two): x is
// the first pixel's input (pixels in_c apart), wc channel co's weights of the tap. The reference's
// arithmetic per channel (DotBlock): input channel i into lane i % 4 as lane + x * w, the rest a
// sequential tail from 0, then ((l0 + l1) + (l2 + l3)) + tail and bias + that. A ymm holds two
// channels' four lanes; the P pixels share each weight load.
template <int P>
void conv_transpose_pixels(const ref::ConvTranspose2dArgs& g, const float* x, const float* wc, int co, int channels,
                           float* out, std::ptrdiff_t pixel_step) {
  const int cin = g.in_c, n4 = cin & ~3;
  const float* w1 = channels == 2 ? wc + cin : wc;
  __m256 acc[P];
#pragma GCC unroll 4
  for (int p = 0; p < P; ++p) acc[p] = _mm256_setzero_ps();
  for (int i = 0; i < n4; i += 4) {
    const __m256 wv = _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(wc + i)), _mm_loadu_ps(w1 + i), 1);
#pragma GCC unroll 4
    for (int p = 0; p < P; ++p) {
      const __m256 xv = _mm256_broadcast_ps(reinterpret_cast<const __m128*>(x + std::ptrdiff_t(p) * cin + i));
      acc[p] = _mm256_add_ps(acc[p], _mm256_mul_ps(xv, wv));
    }
  }
  for (int p = 0; p < P; ++p) {
    alignas(32) float l[8];
    _mm256_store_ps(l, acc[p]);
    const float* xp = x + std::ptrdiff_t(p) * cin;
    for (int h = 0; h < channels; ++h) {
      const float* wh = h ? w1 : wc;
      float tail = 0.0f;
      for (int i = n4; i < cin; ++i) tail += xp[i] * wh[i];
      float v = ((l[4 * h] + l[4 * h + 1]) + (l[4 * h + 2] + l[4 * h + 3])) + tail;
      if (g.bias) v = g.bias[co + h] + v;
      out[std::ptrdiff_t(p) * pixel_step + h] = v;
    }
  }
}

}  // namespace

// The reference's per-element expression (a w0 + b w1) y0 + (c w0 + d w1) y1, one IEEE operation
// at a time (no FMA), 8 channels a step: the same bits as ref::resize_bilinear_nhwc_f32.
void x86_avx2_resize_bilinear(const float* in, int in_h, int in_w, int channels, float* out, int out_h, int out_w,
                              bool align_corners, int oy_begin, int oy_end) {
  namespace rd = ref::detail;
  if (in_h <= 0 || in_w <= 0 || out_w <= 0 || channels <= 0) return;
  const float sy = rd::bilinear_scale(in_h, out_h, align_corners);
  const float sx = rd::bilinear_scale(in_w, out_w, align_corners);
  const std::ptrdiff_t ch = channels;
  for (int oy = oy_begin; oy < oy_end; ++oy) {
    const rd::LinearTap ty = rd::bilinear_tap(sy, oy, in_h, out_h, align_corners);
    const float* row0 = in + std::ptrdiff_t(ty.i0) * in_w * ch;
    const float* row1 = in + std::ptrdiff_t(ty.i1) * in_w * ch;
    float* orow = out + std::ptrdiff_t(oy) * out_w * ch;
    const __m256 y0 = _mm256_set1_ps(ty.w0), y1 = _mm256_set1_ps(ty.w1);
    for (int ox = 0; ox < out_w; ++ox) {
      const rd::LinearTap tx = rd::bilinear_tap(sx, ox, in_w, out_w, align_corners);
      const float *a = row0 + tx.i0 * ch, *b = row0 + tx.i1 * ch, *c = row1 + tx.i0 * ch, *d = row1 + tx.i1 * ch;
      float* o = orow + ox * ch;
      const __m256 x0 = _mm256_set1_ps(tx.w0), x1 = _mm256_set1_ps(tx.w1);
      std::ptrdiff_t i = 0;
      for (; i + 8 <= ch; i += 8) {
        const __m256 top = _mm256_add_ps(_mm256_mul_ps(_mm256_loadu_ps(a + i), x0), _mm256_mul_ps(_mm256_loadu_ps(b + i), x1));
        const __m256 bot = _mm256_add_ps(_mm256_mul_ps(_mm256_loadu_ps(c + i), x0), _mm256_mul_ps(_mm256_loadu_ps(d + i), x1));
        _mm256_storeu_ps(o + i, _mm256_add_ps(_mm256_mul_ps(top, y0), _mm256_mul_ps(bot, y1)));
      }
      for (; i < ch; ++i) o[i] = (a[i] * tx.w0 + b[i] * tx.w1) * ty.w0 + (c[i] * tx.w0 + d[i] * tx.w1) * ty.w1;
    }
  }
}

// The DPT head's transposed convolutions have kernel == stride, so each output pixel (oy, ox) reads
// one tap (oy % s, ox % s) of one input pixel (oy / s, ox / s); along an output row the pixels of
// one kx read consecutive input pixels and the same weights. Other shapes run the reference.
void x86_avx2_conv_transpose(const ref::ConvTranspose2dArgs& g, int oy_begin, int oy_end) {
  if (g.kernel != g.stride || g.in_w <= 0 || g.out_c <= 0) {
    ref::conv_transpose2d_nhwc_f32(g, oy_begin, oy_end);
    return;
  }
  const int s = g.stride, out_w = g.in_w * s, cin = g.in_c;
  const std::ptrdiff_t pixel_step = std::ptrdiff_t(s) * g.out_c;  // next pixel of the same kx
  for (int oy = oy_begin; oy < oy_end; ++oy) {
    const int ky = oy % s, iy = oy / s;
    const float* xrow = g.in + std::ptrdiff_t(iy) * g.in_w * cin;
    for (int kx = 0; kx < s; ++kx) {
      const float* wt = g.w + std::ptrdiff_t(ky * s + kx) * g.out_c * cin;
      for (int ix = 0; ix < g.in_w; ix += 4) {
        const int n = std::min(4, g.in_w - ix);
        const float* x = xrow + std::ptrdiff_t(ix) * cin;
        float* o = g.out + (std::ptrdiff_t(oy) * out_w + ix * s + kx) * g.out_c;
        for (int co = 0; co < g.out_c; co += 2) {
          const int ch = std::min(2, g.out_c - co);
          const float* wc = wt + std::ptrdiff_t(co) * cin;
          switch (n) {
            case 4: conv_transpose_pixels<4>(g, x, wc, co, ch, o + co, pixel_step); break;
            case 3: conv_transpose_pixels<3>(g, x, wc, co, ch, o + co, pixel_step); break;
            case 2: conv_transpose_pixels<2>(g, x, wc, co, ch, o + co, pixel_step); break;
            default: conv_transpose_pixels<1>(g, x, wc, co, ch, o + co, pixel_step); break;
          }
        }
      }
    }
  }
}

void x86_avx2_gelu(float* x, std::size_t n) {
  std::size_t i = 0;
  for (; i + 8 <= n; i += 8) _mm256_storeu_ps(x + i, gelu8(_mm256_loadu_ps(x + i)));
  if (i < n) {
    const __m256i mask = lane_mask(static_cast<int>(n - i));
    _mm256_maskstore_ps(x + i, mask, gelu8(_mm256_maskload_ps(x + i, mask)));
  }
}

extern const FloatOps kX86Avx2FloatOps = {"x86_avx2",          attention,     attention_scratch_floats,
                                          x86_avx2_layer_norm, x86_avx2_gelu, x86_avx2_pose_refine_rows,
                                          x86_avx2_input_absmax, x86_avx2_quantize_input,
                                          x86_avx2_conv_transpose, x86_avx2_resize_bilinear};

}  // namespace dvo::kernels::detail
