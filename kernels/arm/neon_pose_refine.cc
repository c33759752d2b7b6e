// NEON rows of the photometric pose refinement's normal equations (float_ops.h,
// pose_refine_rows; the contract is ref::pose_refine_rows in kernels/reference/pose_refine.cc).
//
// kernels/x86/avx2_pose_refine.cc on two lanes of double: each pixel's terms are the reference's
// operations in the reference's order (the same bits), the row's sums are two lane sums (products
// added by FMA) folded at the end of the row. NEON has no gather, so the bilinear taps' offsets
// are computed and loaded per lane; the projection, the residual, the Jacobian and the 27 sums are
// vector work. A lane that is invalid samples at (0, 0) and is cleared by a mask before any sum.
#include <arm_neon.h>

#include "dvo/kernels/reference.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {
namespace {

inline float64x2_t keep(float64x2_t v, uint64x2_t mask) {
  return vreinterpretq_f64_u64(vandq_u64(vreinterpretq_u64_f64(v), mask));
}

inline float64x2_t pair(double lo, double hi) { return vsetq_lane_f64(hi, vdupq_n_f64(lo), 1); }

// One lane's bilinear cell: the top-left offset and the fractions (sample_bilinear's clamps).
struct Cell {
  std::ptrdiff_t o;
  double ax, ay;
};

inline Cell cell(double u, double v, int width, int height) {
  int x0 = static_cast<int>(u), y0 = static_cast<int>(v);
  if (x0 > width - 2) x0 = width - 2;
  if (y0 > height - 2) y0 = height - 2;
  return {static_cast<std::ptrdiff_t>(y0) * width + x0, u - x0, v - y0};
}

// (m00 (1 - ax) + m01 ax) (1 - ay) + (m10 (1 - ax) + m11 ax) ay for both lanes.
inline float64x2_t bilinear(const float* m, const Cell& c0, const Cell& c1, int width, float64x2_t ax,
                            float64x2_t ay) {
  const float64x2_t one = vdupq_n_f64(1.0);
  const float64x2_t bx = vsubq_f64(one, ax), by = vsubq_f64(one, ay);
  const float64x2_t m00 = pair(m[c0.o], m[c1.o]), m01 = pair(m[c0.o + 1], m[c1.o + 1]);
  const float64x2_t m10 = pair(m[c0.o + width], m[c1.o + width]);
  const float64x2_t m11 = pair(m[c0.o + width + 1], m[c1.o + width + 1]);
  const float64x2_t top = vaddq_f64(vmulq_f64(m00, bx), vmulq_f64(m01, ax));
  const float64x2_t bottom = vaddq_f64(vmulq_f64(m10, bx), vmulq_f64(m11, ax));
  return vaddq_f64(vmulq_f64(top, by), vmulq_f64(bottom, ay));
}

}  // namespace

void arm_neon_pose_refine_rows(const ref::PoseRefineArgs& a, int y_begin, int y_end) {
  const int W = a.width, H = a.height;
  if (W < 2 || H < 2) {  // the reference's degenerate-size clamps; never a model's level
    ref::pose_refine_rows(a, y_begin, y_end);
    return;
  }
  float64x2_t T[12];
  for (int i = 0; i < 12; ++i) T[i] = vdupq_n_f64(a.pose[i]);
  const double inv_fx = 1.0 / a.fx, inv_fy = 1.0 / a.fy;
  const float64x2_t fx = vdupq_n_f64(a.fx), fy = vdupq_n_f64(a.fy), cx = vdupq_n_f64(a.cx), cy = vdupq_n_f64(a.cy);
  const float64x2_t vinv_fx = vdupq_n_f64(inv_fx), zero = vdupq_n_f64(0.0), one = vdupq_n_f64(1.0),
                    half = vdupq_n_f64(0.5);
  const float64x2_t min_z = vdupq_n_f64(ref::kSelfCheckMinZ);
  const float64x2_t u_max = vdupq_n_f64(W - 1.0), v_max = vdupq_n_f64(H - 1.0);
  const float64x2_t huber = vdupq_n_f64(ref::kPoseRefineHuber), half_huber = vdupq_n_f64(0.5 * ref::kPoseRefineHuber);

  for (int y = y_begin; y < y_end; ++y) {
    float64x2_t acc[ref::kPoseRefineRowStats];
    for (float64x2_t& v : acc) v = zero;
    const std::ptrdiff_t row = static_cast<std::ptrdiff_t>(y) * W;
    const float64x2_t Y_ray = vdupq_n_f64((y - a.cy) * inv_fy);
    for (int x = 0; x < W; x += 2) {
      const bool second = x + 1 < W;
      const uint64x2_t in_row = vcombine_u64(vdup_n_u64(~0ull), vdup_n_u64(second ? ~0ull : 0ull));
      const float64x2_t d = pair(a.depth[row + x], second ? a.depth[row + x + 1] : 0.0);
      const float64x2_t xs = pair(x, x + 1.0);
      const float64x2_t X = vmulq_f64(d, vmulq_f64(vsubq_f64(xs, cx), vinv_fx));
      const float64x2_t Yc = vmulq_f64(d, Y_ray), Z = d;
      auto transform = [&](int r) {
        return vaddq_f64(vaddq_f64(vaddq_f64(vmulq_f64(T[4 * r], X), vmulq_f64(T[4 * r + 1], Yc)),
                                   vmulq_f64(T[4 * r + 2], Z)),
                         T[4 * r + 3]);
      };
      const float64x2_t px = transform(0), py = transform(1), pz = transform(2);
      const float64x2_t iz = vdivq_f64(one, pz);
      const float64x2_t u = vaddq_f64(vmulq_f64(vmulq_f64(fx, px), iz), cx);
      const float64x2_t v = vaddq_f64(vmulq_f64(vmulq_f64(fy, py), iz), cy);
      // Ordered compares: a NaN anywhere leaves the lane out, as the reference's !(...) tests do.
      uint64x2_t valid = vandq_u64(in_row, vcgtq_f64(pz, min_z));
      valid = vandq_u64(valid, vandq_u64(vcgeq_f64(u, zero), vcgeq_f64(v, zero)));
      valid = vandq_u64(valid, vandq_u64(vcleq_f64(u, u_max), vcleq_f64(v, v_max)));
      if ((vgetq_lane_u64(valid, 0) | vgetq_lane_u64(valid, 1)) == 0) continue;
      const float64x2_t us = keep(u, valid), vs = keep(v, valid);  // invalid lanes sample (0, 0)
      const Cell c0 = cell(vgetq_lane_f64(us, 0), vgetq_lane_f64(vs, 0), W, H);
      const Cell c1 = cell(vgetq_lane_f64(us, 1), vgetq_lane_f64(vs, 1), W, H);
      const float64x2_t ax = pair(c0.ax, c1.ax), ay = pair(c0.ay, c1.ay);
      const float64x2_t s0 = bilinear(a.prev_grey, c0, c1, W, ax, ay);

      const float64x2_t grey = pair(a.grey[row + x], second ? a.grey[row + x + 1] : 0.0);
      const float64x2_t r = keep(vsubq_f64(s0, grey), valid);
      const float64x2_t ar = vabsq_f64(r);
      const uint64x2_t inlier = vcleq_f64(ar, huber);
      const float64x2_t wgt = keep(vbslq_f64(inlier, one, vdivq_f64(huber, ar)), valid);
      const float64x2_t cost =
          vbslq_f64(inlier, vmulq_f64(vmulq_f64(half, r), r), vmulq_f64(huber, vsubq_f64(ar, half_huber)));
      acc[27] = vaddq_f64(acc[27], keep(cost, valid));
      acc[28] = vaddq_f64(acc[28], keep(one, valid));
      acc[29] = vaddq_f64(acc[29], keep(keep(one, inlier), valid));
      if (a.cost_only) continue;
      const float64x2_t s1 = bilinear(a.prev_grad_x, c0, c1, W, ax, ay);
      const float64x2_t s2 = bilinear(a.prev_grad_y, c0, c1, W, ax, ay);
      const float64x2_t ga = vmulq_f64(vmulq_f64(s1, fx), iz), gb = vmulq_f64(vmulq_f64(s2, fy), iz);
      const float64x2_t gc = vmulq_f64(vnegq_f64(vaddq_f64(vmulq_f64(ga, px), vmulq_f64(gb, py))), iz);
      float64x2_t J[6] = {vsubq_f64(vmulq_f64(py, gc), vmulq_f64(pz, gb)),
                          vsubq_f64(vmulq_f64(pz, ga), vmulq_f64(px, gc)),
                          vsubq_f64(vmulq_f64(px, gb), vmulq_f64(py, ga)), ga, gb, gc};
      for (float64x2_t& j : J) j = keep(j, valid);  // an invalid lane's 1 / pz may be inf
      int k = 0;
      for (int i = 0; i < 6; ++i) {
        const float64x2_t wj = vmulq_f64(wgt, J[i]);
        for (int j = i; j < 6; ++j, ++k) acc[k] = vfmaq_f64(acc[k], wj, J[j]);
        acc[21 + i] = vfmaq_f64(acc[21 + i], wj, r);
      }
    }
    double* out = a.row_stats + static_cast<std::ptrdiff_t>(y) * ref::kPoseRefineRowStats;
    for (int k = 0; k < ref::kPoseRefineRowStats; ++k) out[k] = vaddvq_f64(acc[k]);
  }
}

}  // namespace dvo::kernels::detail
