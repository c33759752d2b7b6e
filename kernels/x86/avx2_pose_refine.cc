// AVX2 + FMA rows of the photometric pose refinement's normal equations (float_ops.h,
// pose_refine_rows; the contract is ref::pose_refine_rows in kernels/reference/pose_refine.cc).
//
// Four pixels a step in double. Each pixel's terms (projection, bilinear samples, residual, Huber
// weight, Jacobian) are the reference's operations in the reference's order, so they are the same
// bits; only the row's sums differ: four lane sums (the products added by FMA) folded at the end
// of the row instead of one running sum. The bilinear taps are gathers of the float maps; a lane
// that is invalid (behind the camera, outside the previous frame, past the row's end) samples at
// (0, 0) and is cleared by a mask before it reaches a sum. A row's result depends on that row
// only, so any split of rows over threads gives the same bits.
#include <immintrin.h>

#include "dvo/kernels/reference.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {
namespace {

inline double hsum(__m256d v) {
  const __m128d s = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
  return _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)));
}

// The four floats at m[idx[i]], widened to double.
inline __m256d gather(const float* m, __m128i idx) { return _mm256_cvtps_pd(_mm_i32gather_ps(m, idx, 4)); }

// The reference's sample_bilinear arithmetic: (m00 (1 - ax) + m01 ax) (1 - ay) + (...) ay.
inline __m256d bilinear(const float* m, __m128i o, int width, __m256d ax, __m256d ay) {
  const __m256d one = _mm256_set1_pd(1.0);
  const __m256d bx = _mm256_sub_pd(one, ax), by = _mm256_sub_pd(one, ay);
  const __m256d top = _mm256_add_pd(_mm256_mul_pd(gather(m, o), bx), _mm256_mul_pd(gather(m + 1, o), ax));
  const __m256d bottom =
      _mm256_add_pd(_mm256_mul_pd(gather(m + width, o), bx), _mm256_mul_pd(gather(m + width + 1, o), ax));
  return _mm256_add_pd(_mm256_mul_pd(top, by), _mm256_mul_pd(bottom, ay));
}

// Four floats from p, lanes at or past `count` zero (the row's last, partial step).
inline __m256d load4(const float* p, int count) {
  if (count >= 4) return _mm256_cvtps_pd(_mm_loadu_ps(p));
  const __m128i lanes = _mm_cmpgt_epi32(_mm_set1_epi32(count), _mm_setr_epi32(0, 1, 2, 3));
  return _mm256_cvtps_pd(_mm_maskload_ps(p, lanes));
}

}  // namespace

void x86_avx2_pose_refine_rows(const ref::PoseRefineArgs& a, int y_begin, int y_end) {
  const int W = a.width, H = a.height;
  if (W < 2 || H < 2) {  // the reference's degenerate-size clamps; never a model's level
    ref::pose_refine_rows(a, y_begin, y_end);
    return;
  }
  __m256d T[12];
  for (int i = 0; i < 12; ++i) T[i] = _mm256_set1_pd(a.pose[i]);
  const double inv_fx = 1.0 / a.fx, inv_fy = 1.0 / a.fy;
  const __m256d fx = _mm256_set1_pd(a.fx), fy = _mm256_set1_pd(a.fy), cx = _mm256_set1_pd(a.cx),
                cy = _mm256_set1_pd(a.cy), vinv_fx = _mm256_set1_pd(inv_fx);
  const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0), half = _mm256_set1_pd(0.5);
  const __m256d min_z = _mm256_set1_pd(ref::kSelfCheckMinZ), u_max = _mm256_set1_pd(W - 1.0),
                v_max = _mm256_set1_pd(H - 1.0);
  const __m256d huber = _mm256_set1_pd(ref::kPoseRefineHuber), half_huber = _mm256_set1_pd(0.5 * ref::kPoseRefineHuber);
  const __m256d sign_bit = _mm256_set1_pd(-0.0);
  const __m256d abs_mask = _mm256_andnot_pd(sign_bit, _mm256_castsi256_pd(_mm256_set1_epi64x(-1)));
  const __m128i x_last = _mm_set1_epi32(W - 2), y_last = _mm_set1_epi32(H - 2), row_len = _mm_set1_epi32(W);
  const __m256d lane_offsets = _mm256_setr_pd(0, 1, 2, 3);

  for (int y = y_begin; y < y_end; ++y) {
    __m256d acc[ref::kPoseRefineRowStats];
    for (__m256d& v : acc) v = zero;
    const std::ptrdiff_t row = static_cast<std::ptrdiff_t>(y) * W;
    const __m256d Y_ray = _mm256_set1_pd((y - a.cy) * inv_fy);
    for (int x = 0; x < W; x += 4) {
      const int count = W - x;
      const __m256d in_row = _mm256_cmp_pd(lane_offsets, _mm256_set1_pd(count), _CMP_LT_OQ);
      const __m256d d = load4(a.depth + row + x, count);
      const __m256d xs = _mm256_add_pd(_mm256_set1_pd(x), lane_offsets);
      const __m256d X = _mm256_mul_pd(d, _mm256_mul_pd(_mm256_sub_pd(xs, cx), vinv_fx));
      const __m256d Yc = _mm256_mul_pd(d, Y_ray), Z = d;
      auto transform = [&](int r) {
        return _mm256_add_pd(
            _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(T[4 * r], X), _mm256_mul_pd(T[4 * r + 1], Yc)),
                          _mm256_mul_pd(T[4 * r + 2], Z)),
            T[4 * r + 3]);
      };
      const __m256d px = transform(0), py = transform(1), pz = transform(2);
      const __m256d iz = _mm256_div_pd(one, pz);
      const __m256d u = _mm256_add_pd(_mm256_mul_pd(_mm256_mul_pd(fx, px), iz), cx);
      const __m256d v = _mm256_add_pd(_mm256_mul_pd(_mm256_mul_pd(fy, py), iz), cy);
      // Ordered compares: a NaN anywhere leaves the lane out, as the reference's !(...) tests do.
      __m256d valid = _mm256_and_pd(in_row, _mm256_cmp_pd(pz, min_z, _CMP_GT_OQ));
      valid = _mm256_and_pd(valid, _mm256_cmp_pd(u, zero, _CMP_GE_OQ));
      valid = _mm256_and_pd(valid, _mm256_cmp_pd(v, zero, _CMP_GE_OQ));
      valid = _mm256_and_pd(valid, _mm256_cmp_pd(u, u_max, _CMP_LE_OQ));
      valid = _mm256_and_pd(valid, _mm256_cmp_pd(v, v_max, _CMP_LE_OQ));
      if (_mm256_movemask_pd(valid) == 0) continue;
      const __m256d us = _mm256_and_pd(u, valid), vs = _mm256_and_pd(v, valid);  // invalid lanes sample (0, 0)
      const __m128i x0 = _mm_min_epi32(_mm256_cvttpd_epi32(us), x_last);
      const __m128i y0 = _mm_min_epi32(_mm256_cvttpd_epi32(vs), y_last);
      const __m256d ax = _mm256_sub_pd(us, _mm256_cvtepi32_pd(x0)), ay = _mm256_sub_pd(vs, _mm256_cvtepi32_pd(y0));
      const __m128i o = _mm_add_epi32(_mm_mullo_epi32(y0, row_len), x0);
      const __m256d s0 = bilinear(a.prev_grey, o, W, ax, ay);
      const __m256d s1 = bilinear(a.prev_grad_x, o, W, ax, ay);
      const __m256d s2 = bilinear(a.prev_grad_y, o, W, ax, ay);

      const __m256d r = _mm256_and_pd(_mm256_sub_pd(s0, load4(a.grey + row + x, count)), valid);
      const __m256d ar = _mm256_and_pd(r, abs_mask);
      const __m256d inlier = _mm256_cmp_pd(ar, huber, _CMP_LE_OQ);
      const __m256d wgt = _mm256_and_pd(_mm256_blendv_pd(_mm256_div_pd(huber, ar), one, inlier), valid);
      const __m256d cost = _mm256_blendv_pd(_mm256_mul_pd(huber, _mm256_sub_pd(ar, half_huber)),
                                            _mm256_mul_pd(_mm256_mul_pd(half, r), r), inlier);
      acc[27] = _mm256_add_pd(acc[27], _mm256_and_pd(cost, valid));
      acc[28] = _mm256_add_pd(acc[28], _mm256_and_pd(one, valid));
      if (a.cost_only) continue;
      const __m256d ga = _mm256_mul_pd(_mm256_mul_pd(s1, fx), iz), gb = _mm256_mul_pd(_mm256_mul_pd(s2, fy), iz);
      const __m256d gc = _mm256_mul_pd(
          _mm256_xor_pd(_mm256_add_pd(_mm256_mul_pd(ga, px), _mm256_mul_pd(gb, py)), sign_bit), iz);
      __m256d J[6] = {_mm256_sub_pd(_mm256_mul_pd(py, gc), _mm256_mul_pd(pz, gb)),
                      _mm256_sub_pd(_mm256_mul_pd(pz, ga), _mm256_mul_pd(px, gc)),
                      _mm256_sub_pd(_mm256_mul_pd(px, gb), _mm256_mul_pd(py, ga)), ga, gb, gc};
      for (__m256d& j : J) j = _mm256_and_pd(j, valid);  // an invalid lane's 1 / pz may be inf
      int k = 0;
      for (int i = 0; i < 6; ++i) {
        const __m256d wj = _mm256_mul_pd(wgt, J[i]);
        for (int j = i; j < 6; ++j, ++k) acc[k] = _mm256_fmadd_pd(wj, J[j], acc[k]);
        acc[21 + i] = _mm256_fmadd_pd(wj, r, acc[21 + i]);
      }
    }
    double* out = a.row_stats + static_cast<std::ptrdiff_t>(y) * ref::kPoseRefineRowStats;
    for (int k = 0; k < ref::kPoseRefineRowStats; ++k) out[k] = hsum(acc[k]);
  }
}

}  // namespace dvo::kernels::detail
