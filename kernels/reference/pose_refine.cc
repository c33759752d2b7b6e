// Photometric pose refinement's kernels (runtime/src/stages/pose_refine.cc): the pyramid level,
// the previous frame's gradients, one level's normal equations per row, their row-order
// reduction, the damped Cholesky step and the left update. The reference is
// models/crocodvo/pose_refine.py; the per-pixel arithmetic is double here (the frame is small and
// the solve is sensitive), the maps float.
//
// Determinism: each row's sums are kept per row and reduced in row order, so the thread count does
// not change the result.
#include <algorithm>
#include <cmath>

#include "common.h"
#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

void downsample2x2(const float* src, int width, int height, float* dst, int y_begin, int y_end) {
  const int w2 = width / 2;
  (void)height;
  for (int y = y_begin; y < y_end; ++y) {
    const float* r0 = src + static_cast<std::ptrdiff_t>(2 * y) * width;
    const float* r1 = r0 + width;
    float* out = dst + static_cast<std::ptrdiff_t>(y) * w2;
    for (int x = 0; x < w2; ++x)
      out[x] = ((r0[2 * x] + r0[2 * x + 1]) + (r1[2 * x] + r1[2 * x + 1])) * 0.25f;
  }
}

void image_gradients(const float* image, int width, int height, float* grad_x, float* grad_y, int y_begin,
                     int y_end) {
  for (int y = y_begin; y < y_end; ++y) {
    const float* row = image + static_cast<std::ptrdiff_t>(y) * width;
    const float* up = image + static_cast<std::ptrdiff_t>(y > 0 ? y - 1 : 0) * width;
    const float* down = image + static_cast<std::ptrdiff_t>(y < height - 1 ? y + 1 : height - 1) * width;
    float* gx = grad_x + static_cast<std::ptrdiff_t>(y) * width;
    float* gy = grad_y + static_cast<std::ptrdiff_t>(y) * width;
    for (int x = 0; x < width; ++x) {
      const int xl = x > 0 ? x - 1 : 0, xr = x < width - 1 ? x + 1 : width - 1;
      gx[x] = (row[xr] - row[xl]) * 0.5f;
      gy[x] = (down[x] - up[x]) * 0.5f;
    }
  }
}

namespace {

// Bilinear samples of three maps of one size at (x, y), in double; false outside
// [0, width-1] x [0, height-1] (sample_bilinear's rule).
bool sample_three(const float* m0, const float* m1, const float* m2, int width, int height, double x, double y,
                  double out[3]) {
  if (!(x >= 0.0 && y >= 0.0 && x <= width - 1 && y <= height - 1)) return false;
  int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
  if (x0 > width - 2) x0 = width > 1 ? width - 2 : 0;
  if (y0 > height - 2) y0 = height > 1 ? height - 2 : 0;
  const int dx = width > 1 ? 1 : 0;
  const std::ptrdiff_t dy = height > 1 ? width : 0;
  const double ax = x - x0, ay = y - y0;
  const std::ptrdiff_t o = static_cast<std::ptrdiff_t>(y0) * width + x0;
  const float* maps[3] = {m0, m1, m2};
  for (int k = 0; k < 3; ++k) {
    const float* m = maps[k];
    const double top = m[o] * (1.0 - ax) + m[o + dx] * ax;
    const double bottom = m[o + dy] * (1.0 - ax) + m[o + dy + dx] * ax;
    out[k] = top * (1.0 - ay) + bottom * ay;
  }
  return true;
}

}  // namespace

void pose_refine_rows(const PoseRefineArgs& a, int y_begin, int y_end) {
  const double* T = a.pose;
  // One division a pixel (1 / P.z): the rest are multiplications by reciprocals.
  const double inv_fx = 1.0 / a.fx, inv_fy = 1.0 / a.fy;
  for (int y = y_begin; y < y_end; ++y) {
    double acc[kPoseRefineRowStats] = {0};
    const std::ptrdiff_t row = static_cast<std::ptrdiff_t>(y) * a.width;
    const double ray_y = (y - a.cy) * inv_fy;
    for (int x = 0; x < a.width; ++x) {
      const double d = a.depth[row + x];
      const double X = d * ((x - a.cx) * inv_fx), Y = d * ray_y, Z = d;
      const double px = T[0] * X + T[1] * Y + T[2] * Z + T[3];
      const double py = T[4] * X + T[5] * Y + T[6] * Z + T[7];
      const double pz = T[8] * X + T[9] * Y + T[10] * Z + T[11];
      if (!(pz > kSelfCheckMinZ)) continue;
      const double iz = 1.0 / pz;
      const double u = a.fx * px * iz + a.cx, v = a.fy * py * iz + a.cy;
      double s[3];
      if (!sample_three(a.prev_grey, a.prev_grad_x, a.prev_grad_y, a.width, a.height, u, v, s)) continue;
      const double r = s[0] - static_cast<double>(a.grey[row + x]);
      const double ar = std::fabs(r);
      const bool inlier = ar <= kPoseRefineHuber;
      const double wgt = inlier ? 1.0 : kPoseRefineHuber / ar;
      acc[27] += inlier ? 0.5 * r * r : kPoseRefineHuber * (ar - 0.5 * kPoseRefineHuber);
      acc[28] += 1.0;
      acc[29] += inlier ? 1.0 : 0.0;
      if (a.cost_only) continue;
      // g = dr/dP; the left update moves P by w x P + v, so dr/dv = g and dr/dw = P x g.
      const double ga = s[1] * a.fx * iz, gb = s[2] * a.fy * iz;
      const double gc = -(ga * px + gb * py) * iz;
      const double J[6] = {py * gc - pz * gb, pz * ga - px * gc, px * gb - py * ga, ga, gb, gc};
      int k = 0;
      for (int i = 0; i < 6; ++i) {
        const double wj = wgt * J[i];
        for (int j = i; j < 6; ++j) acc[k++] += wj * J[j];
        acc[21 + i] += wj * r;
      }
    }
    double* out = a.row_stats + static_cast<std::ptrdiff_t>(y) * kPoseRefineRowStats;
    for (int k = 0; k < kPoseRefineRowStats; ++k) out[k] = acc[k];
  }
}

PoseRefineSums pose_refine_reduce(const double* row_stats, int height) {
  double total[kPoseRefineRowStats] = {0};
  for (int y = 0; y < height; ++y)
    for (int k = 0; k < kPoseRefineRowStats; ++k) total[k] += row_stats[static_cast<std::ptrdiff_t>(y) * kPoseRefineRowStats + k];
  PoseRefineSums s;
  int k = 0;
  for (int i = 0; i < 6; ++i)
    for (int j = i; j < 6; ++j) s.H[6 * i + j] = s.H[6 * j + i] = total[k++];
  for (int i = 0; i < 6; ++i) s.g[i] = total[21 + i];
  s.cost = total[27];
  s.valid = total[28];
  s.inliers = total[29];
  return s;
}

bool pose_refine_step(const PoseRefineSums& s, double step[6]) {
  double A[6][6], L[6][6] = {{0}};
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) A[i][j] = s.H[6 * i + j] + (i == j ? kPoseRefineDamping * s.H[6 * i + j] : 0.0);
  for (int j = 0; j < 6; ++j) {
    double diag = A[j][j];
    for (int k = 0; k < j; ++k) diag -= L[j][k] * L[j][k];
    if (!(diag > 0.0)) return false;
    L[j][j] = std::sqrt(diag);
    for (int i = j + 1; i < 6; ++i) {
      double v = A[i][j];
      for (int k = 0; k < j; ++k) v -= L[i][k] * L[j][k];
      L[i][j] = v / L[j][j];
    }
  }
  double z[6];
  for (int i = 0; i < 6; ++i) {  // L z = g
    double v = s.g[i];
    for (int k = 0; k < i; ++k) v -= L[i][k] * z[k];
    z[i] = v / L[i][i];
  }
  for (int i = 5; i >= 0; --i) {  // L^T x = z, step = -x
    double v = z[i];
    for (int k = i + 1; k < 6; ++k) v -= L[k][i] * step[k];
    step[i] = v / L[i][i];
  }
  for (int i = 0; i < 6; ++i) {
    step[i] = -step[i];
    if (!std::isfinite(step[i])) return false;
  }
  return true;
}

void pose_refine_apply(const double step[6], double pose[12]) {
  double R[9];
  axis_angle_to_rotation(step[0], step[1], step[2], R);
  double out[12];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 4; ++j) {
      double v = 0;
      for (int l = 0; l < 3; ++l) v += R[3 * i + l] * pose[4 * l + j];
      out[4 * i + j] = v + (j == 3 ? step[3 + i] : 0.0);
    }
  }
  for (int k = 0; k < 12; ++k) pose[k] = out[k];
}

void matrix_to_axis_angle(const double T[12], double out[3]) {
  const double w[3] = {0.5 * (T[9] - T[6]), 0.5 * (T[2] - T[8]), 0.5 * (T[4] - T[1])};
  const double s = std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
  const double c = 0.5 * (T[0] + T[5] + T[10] - 1.0);
  if (s > 1e-8 || c > 0) {
    const double factor = s > 1e-8 ? std::atan2(s, c) / s : 1.0;
    for (int i = 0; i < 3; ++i) out[i] = w[i] * factor;
    return;
  }
  // theta ~ pi: sin theta ~ 0 has lost the axis; read it from the symmetric part (R + I) / 2 = a a^T,
  // along its largest diagonal entry, with the sign that w (what is left of sin theta * a) gives.
  const double theta = std::atan2(s, c);
  int i = 0;
  for (int j = 1; j < 3; ++j)
    if (T[5 * j] > T[5 * i]) i = j;
  double a[3];
  const double aii = std::sqrt(std::max(0.0, 0.5 * (T[5 * i] + 1.0)));
  for (int j = 0; j < 3; ++j) a[j] = j == i ? aii : (aii > 0 ? 0.25 * (T[4 * i + j] + T[4 * j + i]) / aii : 0.0);
  const double norm = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
  const double sign = a[0] * w[0] + a[1] * w[1] + a[2] * w[2] < 0 ? -1.0 : 1.0;
  for (int j = 0; j < 3; ++j) out[j] = norm > 0 ? sign * theta * a[j] / norm : 0.0;
}

}  // namespace dvo::kernels::ref
