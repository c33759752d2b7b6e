// NEON float ops (float_ops.h) for both Arm families: attention, LayerNorm, GELU, the int8
// convolution's input. The same algorithms as kernels/x86/avx2_float_ops.cc on 4-lane vectors (see
// there): transposed keys in scratch, 4 query rows x 16 keys score tiles, unnormalised softmax
// scaled at the end, 4 rows x 16 channels value tiles; LayerNorm bit-identical to the reference;
// GELU through A&S 7.1.26; the conv input's max and integers bit-identical to the reference.
#include <arm_neon.h>

#include <cmath>
#include <cstdint>
#include <cstring>

#include "dvo/kernels/float_ops.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {
namespace {

constexpr int kRows = 4;
constexpr int kKeyTile = 16;  // four q registers

// exp(x) for x <= 0: the x86 file's range reduction and degree-7 polynomial.
inline float32x4_t exp_nonpositive(float32x4_t x) {
  x = vmaxq_f32(x, vdupq_n_f32(-87.0f));
  const float32x4_t n = vrndnq_f32(vmulq_f32(x, vdupq_n_f32(1.44269504088896341f)));
  float32x4_t r = vfmsq_f32(x, n, vdupq_n_f32(0.693145751953125f));
  r = vfmsq_f32(r, n, vdupq_n_f32(1.428606765330187045e-06f));
  float32x4_t p = vdupq_n_f32(1.0f / 5040.0f);
  p = vfmaq_f32(vdupq_n_f32(1.0f / 720.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f / 120.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f / 24.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f / 6.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(0.5f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f), p, r);
  p = vfmaq_f32(vdupq_n_f32(1.0f), p, r);
  const int32x4_t e = vshlq_n_s32(vaddq_s32(vcvtq_s32_f32(n), vdupq_n_s32(127)), 23);
  return vmulq_f32(p, vreinterpretq_f32_s32(e));
}

// Scalar lanes of the same formula, for tails (one element through a vector).
inline float exp_nonpositive1(float x) { return vgetq_lane_f32(exp_nonpositive(vdupq_n_f32(x)), 0); }

template <int R>
void score_rows(const float* const* q, const float* kt, int nkp, int hd, float scale, float* s) {
  for (int t = 0; t < nkp; t += kKeyTile) {
    float32x4_t acc[R][4];
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r)
      #pragma GCC unroll 8
      for (int c = 0; c < 4; ++c) acc[r][c] = vdupq_n_f32(0.0f);
    const float* kp = kt + t;
    for (int d = 0; d < hd; ++d, kp += nkp) {
      const float32x4_t k0 = vld1q_f32(kp), k1 = vld1q_f32(kp + 4), k2 = vld1q_f32(kp + 8), k3 = vld1q_f32(kp + 12);
#pragma GCC unroll 4
      for (int r = 0; r < R; ++r) {
        const float32x4_t qv = vdupq_n_f32(q[r][d]);
        acc[r][0] = vfmaq_f32(acc[r][0], qv, k0);
        acc[r][1] = vfmaq_f32(acc[r][1], qv, k1);
        acc[r][2] = vfmaq_f32(acc[r][2], qv, k2);
        acc[r][3] = vfmaq_f32(acc[r][3], qv, k3);
      }
    }
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r)
      #pragma GCC unroll 8
      for (int c = 0; c < 4; ++c) vst1q_f32(s + std::ptrdiff_t(r) * nkp + t + 4 * c, vmulq_n_f32(acc[r][c], scale));
  }
}

// exp(s - max) four vectors at a time: the polynomial is a chain of dependent FMAs, and four
// independent chains keep an in-order core (Cortex-A55) issuing where one would stall on each
// FMA's latency (bench/arm/predict.py: 61 cycles per vector on the A55 model with one chain).
float softmax_unnormalised(float* s, int n) {
  float32x4_t mx = vdupq_n_f32(s[0]);
  int t = 0;
  for (; t + 4 <= n; t += 4) mx = vmaxq_f32(mx, vld1q_f32(s + t));
  float m = vmaxvq_f32(mx);
  for (; t < n; ++t) m = s[t] > m ? s[t] : m;
  const float32x4_t mv = vdupq_n_f32(m);
  float32x4_t sum[4] = {vdupq_n_f32(0.0f), vdupq_n_f32(0.0f), vdupq_n_f32(0.0f), vdupq_n_f32(0.0f)};
  t = 0;
  for (; t + 16 <= n; t += 16) {
    float32x4_t e[4];
    #pragma GCC unroll 4
    for (int k = 0; k < 4; ++k) e[k] = exp_nonpositive(vsubq_f32(vld1q_f32(s + t + 4 * k), mv));
    #pragma GCC unroll 4
    for (int k = 0; k < 4; ++k) {
      vst1q_f32(s + t + 4 * k, e[k]);
      sum[k] = vaddq_f32(sum[k], e[k]);
    }
  }
  for (; t + 4 <= n; t += 4) {
    const float32x4_t e = exp_nonpositive(vsubq_f32(vld1q_f32(s + t), mv));
    vst1q_f32(s + t, e);
    sum[0] = vaddq_f32(sum[0], e);
  }
  float tail = 0.0f;
  for (; t < n; ++t) {
    s[t] = exp_nonpositive1(s[t] - m);
    tail += s[t];
  }
  return 1.0f / (vaddvq_f32(vaddq_f32(vaddq_f32(sum[0], sum[1]), vaddq_f32(sum[2], sum[3]))) + tail);
}

// out_r[j0 .. j0 + 4W) = inv_r * sum_t p[r][t] v[t][...].
template <int R, int W>
void weighted_values(const float* p, int nkp, const float* v, int ldv, int n, int j0, const float* inv,
                     float* const* out) {
  float32x4_t acc[R][W];
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w) acc[r][w] = vdupq_n_f32(0.0f);
  const float* vr = v + j0;
  for (int t = 0; t < n; ++t, vr += ldv) {
    float32x4_t vv[W];
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w) vv[w] = vld1q_f32(vr + 4 * w);
#pragma GCC unroll 4
    for (int r = 0; r < R; ++r) {
      const float pb = p[std::ptrdiff_t(r) * nkp + t];
      #pragma GCC unroll 8
      for (int w = 0; w < W; ++w) acc[r][w] = vfmaq_n_f32(acc[r][w], vv[w], pb);
    }
  }
  #pragma GCC unroll 8
  for (int r = 0; r < R; ++r)
    #pragma GCC unroll 8
    for (int w = 0; w < W; ++w) vst1q_f32(out[r] + j0 + 4 * w, vmulq_n_f32(acc[r][w], inv[r]));
}

// Every channel of R rows: 16-channel tiles, then 4, then one lane at a time (the same
// multiply-adds).
template <int R>
void weighted_value_rows(const float* s, int nkp, const float* v, int ldv, int n, int hd, const float* inv,
                         float* const* out) {
  int j = 0;
  for (; j + 16 <= hd; j += 16) weighted_values<R, 4>(s, nkp, v, ldv, n, j, inv, out);
  for (; j + 4 <= hd; j += 4) weighted_values<R, 1>(s, nkp, v, ldv, n, j, inv, out);
  for (; j < hd; ++j) {
    #pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      float acc = 0.0f;
      const float* pr = s + std::ptrdiff_t(r) * nkp;
      for (int t = 0; t < n; ++t) acc = std::fma(pr[t], v[std::ptrdiff_t(t) * ldv + j], acc);
      out[r][j] = acc * inv[r];
    }
  }
}

#include "internal/attention_driver.inc"

// The reference's double-precision arithmetic lane for lane (lanes 0-1 and 2-3 of its four
// partial sums in two float64x2 registers): bit-identical.
void layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float eps, float* y, int ldy,
                int dim, int row_begin, int row_end) {
  if (dim <= 0) return;
  const int d4 = dim & ~3;
  for (int r = row_begin; r < row_end; ++r) {
    const float* xr = x + std::ptrdiff_t(r) * ldx;
    float* yr = y + std::ptrdiff_t(r) * ldy;
    float64x2_t s01 = vdupq_n_f64(0.0), s23 = vdupq_n_f64(0.0);
    for (int i = 0; i < d4; i += 4) {
      const float32x4_t v = vld1q_f32(xr + i);
      s01 = vaddq_f64(s01, vcvt_f64_f32(vget_low_f32(v)));
      s23 = vaddq_f64(s23, vcvt_high_f64_f32(v));
    }
    double sl[4] = {vgetq_lane_f64(s01, 0), vgetq_lane_f64(s01, 1), vgetq_lane_f64(s23, 0), vgetq_lane_f64(s23, 1)};
    for (int i = d4; i < dim; ++i) sl[0] += xr[i];
    const double mean = ((sl[0] + sl[1]) + (sl[2] + sl[3])) / dim;
    const float64x2_t mv = vdupq_n_f64(mean);
    float64x2_t q01 = vdupq_n_f64(0.0), q23 = vdupq_n_f64(0.0);
    for (int i = 0; i < d4; i += 4) {
      const float32x4_t v = vld1q_f32(xr + i);
      const float64x2_t a = vsubq_f64(vcvt_f64_f32(vget_low_f32(v)), mv);
      const float64x2_t b = vsubq_f64(vcvt_high_f64_f32(v), mv);
      q01 = vaddq_f64(q01, vmulq_f64(a, a));
      q23 = vaddq_f64(q23, vmulq_f64(b, b));
    }
    double ql[4] = {vgetq_lane_f64(q01, 0), vgetq_lane_f64(q01, 1), vgetq_lane_f64(q23, 0), vgetq_lane_f64(q23, 1)};
    for (int i = d4; i < dim; ++i) {
      const double dd = xr[i] - mean;
      ql[0] += dd * dd;
    }
    const double var = ((ql[0] + ql[1]) + (ql[2] + ql[3])) / dim;
    const double rstd = 1.0 / std::sqrt(var + static_cast<double>(eps));
    const float64x2_t rv = vdupq_n_f64(rstd);
    int j = 0;
    for (; j < d4; j += 4) {
      const float32x4_t v = vld1q_f32(xr + j);
      float64x2_t a = vmulq_f64(vsubq_f64(vcvt_f64_f32(vget_low_f32(v)), mv), rv);
      float64x2_t b = vmulq_f64(vsubq_f64(vcvt_high_f64_f32(v), mv), rv);
      if (gamma) {
        const float32x4_t gv = vld1q_f32(gamma + j);
        a = vmulq_f64(a, vcvt_f64_f32(vget_low_f32(gv)));
        b = vmulq_f64(b, vcvt_high_f64_f32(gv));
      }
      if (beta) {
        const float32x4_t bv = vld1q_f32(beta + j);
        a = vaddq_f64(a, vcvt_f64_f32(vget_low_f32(bv)));
        b = vaddq_f64(b, vcvt_high_f64_f32(bv));
      }
      vst1q_f32(yr + j, vcombine_f32(vcvt_f32_f64(a), vcvt_f32_f64(b)));
    }
    for (; j < dim; ++j) {
      double v = (xr[j] - mean) * rstd;
      if (gamma) v *= gamma[j];
      if (beta) v += beta[j];
      yr[j] = static_cast<float>(v);
    }
  }
}

inline float32x4_t gelu4(float32x4_t x) {
  const float32x4_t a = vmulq_f32(x, vdupq_n_f32(0.70710678118654752f));
  const float32x4_t abs_a = vabsq_f32(a);
  const float32x4_t t = vdivq_f32(vdupq_n_f32(1.0f), vfmaq_f32(vdupq_n_f32(1.0f), abs_a, vdupq_n_f32(0.3275911f)));
  float32x4_t p = vdupq_n_f32(1.061405429f);
  p = vfmaq_f32(vdupq_n_f32(-1.453152027f), p, t);
  p = vfmaq_f32(vdupq_n_f32(1.421413741f), p, t);
  p = vfmaq_f32(vdupq_n_f32(-0.284496736f), p, t);
  p = vfmaq_f32(vdupq_n_f32(0.254829592f), p, t);
  p = vmulq_f32(p, t);
  const float32x4_t e = exp_nonpositive(vnegq_f32(vmulq_f32(abs_a, abs_a)));
  const float32x4_t erf_abs = vfmsq_f32(vdupq_n_f32(1.0f), p, e);
  const uint32x4_t sign = vandq_u32(vreinterpretq_u32_f32(a), vdupq_n_u32(0x80000000u));
  const float32x4_t erf = vreinterpretq_f32_u32(vorrq_u32(vreinterpretq_u32_f32(erf_abs), sign));
  return vmulq_f32(vmulq_n_f32(x, 0.5f), vaddq_f32(vdupq_n_f32(1.0f), erf));
}

// Four vectors at a time for the same reason as the softmax: independent polynomial chains.
void gelu(float* x, std::size_t n) {
  std::size_t i = 0;
  for (; i + 16 <= n; i += 16) {
    float32x4_t y[4];
    #pragma GCC unroll 4
    for (int k = 0; k < 4; ++k) y[k] = gelu4(vld1q_f32(x + i + 4 * k));
    #pragma GCC unroll 4
    for (int k = 0; k < 4; ++k) vst1q_f32(x + i + 4 * k, y[k]);
  }
  for (; i + 4 <= n; i += 4) vst1q_f32(x + i, gelu4(vld1q_f32(x + i)));
  for (; i < n; ++i) x[i] = vgetq_lane_f32(gelu4(vdupq_n_f32(x[i])), 0);
}

// The int8 convolution's input, bit-identical to kernels/reference/quant.cc: maxnm / minnm are
// fmax / fmin (a NaN loses), vrndnq is nearbyint in the default rounding mode.
float input_absmax(const float* in, std::size_t begin, std::size_t end, bool relu) {
  float32x4_t acc = vdupq_n_f32(0.0f);
  const float32x4_t zero = vdupq_n_f32(0.0f);
  std::size_t i = begin;
  for (; i + 4 <= end; i += 4) {
    const float32x4_t x = vld1q_f32(in + i);
    acc = vmaxnmq_f32(acc, relu ? vmaxnmq_f32(x, zero) : vabsq_f32(x));
  }
  float amax = vmaxnmvq_f32(acc);
  for (; i < end; ++i) amax = std::fmax(amax, relu ? std::fmax(in[i], 0.0f) : std::fabs(in[i]));
  return amax;
}

inline int32x4_t quantize4(float32x4_t x, float32x4_t inv, bool relu) {
  if (relu) x = vmaxnmq_f32(x, vdupq_n_f32(0.0f));
  const float32x4_t r = vrndnq_f32(vmulq_f32(x, inv));
  return vcvtq_s32_f32(vminnmq_f32(vdupq_n_f32(127.0f), vmaxnmq_f32(vdupq_n_f32(-127.0f), r)));
}

void quantize_input(const float* in, std::size_t begin, std::size_t end, int in_c, int in_c_pad, float inv,
                    bool relu, int8_t* q) {
  const float32x4_t iv = vdupq_n_f32(inv);
  for (std::size_t p = begin; p < end; ++p) {
    const float* x = in + p * std::size_t(in_c);
    int8_t* o = q + p * std::size_t(in_c_pad);
    int c = 0;
    for (; c + 16 <= in_c; c += 16) {
      const int16x8_t lo = vcombine_s16(vmovn_s32(quantize4(vld1q_f32(x + c), iv, relu)),
                                        vmovn_s32(quantize4(vld1q_f32(x + c + 4), iv, relu)));
      const int16x8_t hi = vcombine_s16(vmovn_s32(quantize4(vld1q_f32(x + c + 8), iv, relu)),
                                        vmovn_s32(quantize4(vld1q_f32(x + c + 12), iv, relu)));
      vst1q_s8(o + c, vcombine_s8(vmovn_s16(lo), vmovn_s16(hi)));
    }
    // Four at a time too: the small models' heads have 12 and 24 channels.
    for (; c + 4 <= in_c; c += 4) {
      const int16x4_t h = vmovn_s32(quantize4(vld1q_f32(x + c), iv, relu));
      const int8x8_t b = vmovn_s16(vcombine_s16(h, h));
      vst1_lane_s32(reinterpret_cast<int32_t*>(o + c), vreinterpret_s32_s8(b), 0);
    }
    for (; c < in_c; ++c) {
      const float v = relu ? std::fmax(x[c], 0.0f) : x[c];
      o[c] = static_cast<int8_t>(std::fmin(127.0f, std::fmax(-127.0f, std::nearbyint(v * inv))));
    }
    for (; c < in_c_pad; ++c) o[c] = 0;
  }
}

}  // namespace

extern const FloatOps kArmNeonFloatOps = {"arm_neon", attention, attention_scratch_floats, layer_norm, gelu,
                                           arm_neon_pose_refine_rows, input_absmax, quantize_input,
                                           ref::conv_transpose2d_nhwc_f32, ref::resize_bilinear_nhwc_f32};

}  // namespace dvo::kernels::detail
