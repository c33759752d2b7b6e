// AVX2 + FMA rows of the photometric pose refinement's normal equations (float_ops.h,
// pose_refine_rows; the contract is ref::pose_refine_rows in kernels/reference/pose_refine.cc).
//
// Four pixels a step in double. Each pixel's terms (projection, bilinear samples, residual, Huber
// weight, Jacobian) are the reference's operations in the reference's order, so they are the same
// bits; only the row's sums differ: four lane sums (the products added by FMA) folded at the end
// of the row instead of one running sum. The bilinear taps are 8-byte loads of the float maps; a
// lane that is invalid (behind the camera, outside the previous frame, past the row's end) samples at
// (0, 0) and is cleared by a mask before it reaches a sum. A row's result depends on that row
// only, so any split of rows over threads gives the same bits.
//
// Two passes over blocks of a row: the first computes the pixels' terms into a small buffer, the
// second adds the 27 products of H and g into accumulators held in registers, 13 and 14 at a
// time: all 27 at once would not fit the 16 registers, and spilling them costs a store per
// product per step.
#include <immintrin.h>

#include "dvo/kernels/reference.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {
namespace {

inline double hsum(__m256d v) {
  const __m128d s = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
  return _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)));
}

// The taps m[o] and m[o + 1] of four lanes, widened to double: one 8-byte load per lane and two
// shuffles, where four-element gathers are slow on the CPUs this family targets.
inline void tap_pairs(const float* m, const int o[4], __m256d* left, __m256d* right) {
  const __m128 ab = _mm_loadh_pi(_mm_castpd_ps(_mm_load_sd(reinterpret_cast<const double*>(m + o[0]))),
                                 reinterpret_cast<const __m64*>(m + o[1]));
  const __m128 cd = _mm_loadh_pi(_mm_castpd_ps(_mm_load_sd(reinterpret_cast<const double*>(m + o[2]))),
                                 reinterpret_cast<const __m64*>(m + o[3]));
  *left = _mm256_cvtps_pd(_mm_shuffle_ps(ab, cd, _MM_SHUFFLE(2, 0, 2, 0)));
  *right = _mm256_cvtps_pd(_mm_shuffle_ps(ab, cd, _MM_SHUFFLE(3, 1, 3, 1)));
}

// The reference's sample_bilinear arithmetic: (m00 (1 - ax) + m01 ax) (1 - ay) + (...) ay.
inline __m256d bilinear(const float* m, const int o[4], int width, __m256d ax, __m256d ay) {
  const __m256d one = _mm256_set1_pd(1.0);
  const __m256d bx = _mm256_sub_pd(one, ax), by = _mm256_sub_pd(one, ay);
  __m256d m00, m01, m10, m11;
  tap_pairs(m, o, &m00, &m01);
  tap_pairs(m + width, o, &m10, &m11);
  const __m256d top = _mm256_add_pd(_mm256_mul_pd(m00, bx), _mm256_mul_pd(m01, ax));
  const __m256d bottom = _mm256_add_pd(_mm256_mul_pd(m10, bx), _mm256_mul_pd(m11, ax));
  return _mm256_add_pd(_mm256_mul_pd(top, by), _mm256_mul_pd(bottom, ay));
}

// Four floats from p, lanes at or past `count` zero (the row's last, partial step).
inline __m256d load4(const float* p, int count) {
  if (count >= 4) return _mm256_cvtps_pd(_mm_loadu_ps(p));
  const __m128i lanes = _mm_cmpgt_epi32(_mm_set1_epi32(count), _mm_setr_epi32(0, 1, 2, 3));
  return _mm256_cvtps_pd(_mm_maskload_ps(p, lanes));
}

// A step's four pixels as the products need them: J (zero in invalid lanes), w J, r.
struct PixelTerms {
  __m256d J[6], wJ[6], r;
};
constexpr int kBlockSteps = 16;   // 64 pixels: 6.5 KB of terms, in L1
constexpr int kProducts = 27;     // H's upper triangle (21, row by row) and g (6)
static_assert(kProducts + 3 == ref::kPoseRefineRowStats, "the products, then cost, valid and inlier counts");

// acc[k] for H's entry (i, j), i <= j, row by row: the k of (i, i).
constexpr int diagonal(int i) { return i * 6 - i * (i - 1) / 2; }

// Rows i0 .. i1 - 1 of H and their entries of g, over the block's steps in order: acc[k] gets
// the same FMAs in the same order as one running sum per product would.
template <int i0, int i1>
inline void accumulate_rows(const PixelTerms* block, int n, __m256d* acc) {
  constexpr int h0 = diagonal(i0), h1 = diagonal(i1), nh = h1 - h0, ng = i1 - i0;
  // Fully unrolled, or the accumulators live on the stack.
  __m256d h[nh], g[ng];
#pragma GCC unroll 16
  for (int k = 0; k < nh; ++k) h[k] = acc[h0 + k];
#pragma GCC unroll 16
  for (int i = 0; i < ng; ++i) g[i] = acc[21 + i0 + i];
  for (int s = 0; s < n; ++s) {
    const PixelTerms& t = block[s];
#pragma GCC unroll 6
    for (int i = i0; i < i1; ++i) {
      const __m256d wj = t.wJ[i];
#pragma GCC unroll 6
      for (int j = i; j < 6; ++j) h[diagonal(i) - h0 + j - i] = _mm256_fmadd_pd(wj, t.J[j], h[diagonal(i) - h0 + j - i]);
      g[i - i0] = _mm256_fmadd_pd(wj, t.r, g[i - i0]);
    }
  }
#pragma GCC unroll 16
  for (int k = 0; k < nh; ++k) acc[h0 + k] = h[k];
#pragma GCC unroll 16
  for (int i = 0; i < ng; ++i) acc[21 + i0 + i] = g[i];
}

// H rows 0-1 (11 entries, 2 of g) then rows 2-5 (10 entries, 4 of g): 13 and 14 accumulators.
inline void accumulate_products(const PixelTerms* block, int n, __m256d* acc) {
  if (n == 0) return;
  accumulate_rows<0, 2>(block, n, acc);
  accumulate_rows<2, 6>(block, n, acc);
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
    __m256d acc[kProducts];
    for (__m256d& v : acc) v = zero;
    __m256d cost_sum = zero, valid_sum = zero, inlier_sum = zero;
    const std::ptrdiff_t row = static_cast<std::ptrdiff_t>(y) * W;
    const __m256d Y_ray = _mm256_set1_pd((y - a.cy) * inv_fy);
    PixelTerms block[kBlockSteps];
    int in_block = 0;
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
      alignas(16) int o[4];
      _mm_store_si128(reinterpret_cast<__m128i*>(o), _mm_add_epi32(_mm_mullo_epi32(y0, row_len), x0));
      const __m256d s0 = bilinear(a.prev_grey, o, W, ax, ay);

      const __m256d r = _mm256_and_pd(_mm256_sub_pd(s0, load4(a.grey + row + x, count)), valid);
      const __m256d ar = _mm256_and_pd(r, abs_mask);
      const __m256d inlier = _mm256_cmp_pd(ar, huber, _CMP_LE_OQ);
      const __m256d wgt = _mm256_and_pd(_mm256_blendv_pd(_mm256_div_pd(huber, ar), one, inlier), valid);
      const __m256d cost = _mm256_blendv_pd(_mm256_mul_pd(huber, _mm256_sub_pd(ar, half_huber)),
                                            _mm256_mul_pd(_mm256_mul_pd(half, r), r), inlier);
      cost_sum = _mm256_add_pd(cost_sum, _mm256_and_pd(cost, valid));
      valid_sum = _mm256_add_pd(valid_sum, _mm256_and_pd(one, valid));
      inlier_sum = _mm256_add_pd(inlier_sum, _mm256_and_pd(_mm256_and_pd(one, inlier), valid));
      if (a.cost_only) continue;
      const __m256d s1 = bilinear(a.prev_grad_x, o, W, ax, ay);
      const __m256d s2 = bilinear(a.prev_grad_y, o, W, ax, ay);
      const __m256d ga = _mm256_mul_pd(_mm256_mul_pd(s1, fx), iz), gb = _mm256_mul_pd(_mm256_mul_pd(s2, fy), iz);
      const __m256d gc = _mm256_mul_pd(
          _mm256_xor_pd(_mm256_add_pd(_mm256_mul_pd(ga, px), _mm256_mul_pd(gb, py)), sign_bit), iz);
      __m256d J[6] = {_mm256_sub_pd(_mm256_mul_pd(py, gc), _mm256_mul_pd(pz, gb)),
                      _mm256_sub_pd(_mm256_mul_pd(pz, ga), _mm256_mul_pd(px, gc)),
                      _mm256_sub_pd(_mm256_mul_pd(px, gb), _mm256_mul_pd(py, ga)), ga, gb, gc};
      PixelTerms& t = block[in_block++];
#pragma GCC unroll 6
      for (int i = 0; i < 6; ++i) {
        t.J[i] = _mm256_and_pd(J[i], valid);  // an invalid lane's 1 / pz may be inf
        t.wJ[i] = _mm256_mul_pd(wgt, t.J[i]);
      }
      t.r = r;
      if (in_block == kBlockSteps) {
        accumulate_products(block, in_block, acc);
        in_block = 0;
      }
    }
    accumulate_products(block, in_block, acc);
    double* out = a.row_stats + static_cast<std::ptrdiff_t>(y) * ref::kPoseRefineRowStats;
    for (int k = 0; k < kProducts; ++k) out[k] = hsum(acc[k]);
    out[27] = hsum(cost_sum);
    out[28] = hsum(valid_sum);
    out[29] = hsum(inlier_sum);
  }
}

}  // namespace dvo::kernels::detail
