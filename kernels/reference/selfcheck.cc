// The run-time self-check's kernels (runtime/src/stages/self_check.cc, docs/EVALUATION.md): the
// grey copy of an input frame at the model's resolution, the bilinear sampler, the warp of the
// previous frame into the current view, and the reduction of its per-row sums to the frame's score.
//
// Determinism: every pixel is computed by the same float operations whichever row range or thread
// handles it (the library is built with -ffp-contract=off), per-row sums are kept per row and
// reduced in row order, so 1 and 2 threads give bit-identical scores and confidence maps.
#include <cmath>

#include "common.h"
#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

void image_to_grey(const uint8_t* image, int width, int height, std::ptrdiff_t stride, bool bgr, float* grey,
                   int out_w, int out_h, int y_begin, int y_end) {
  if (width <= 0 || height <= 0 || out_w <= 0 || out_h <= 0) return;
  const int ir = bgr ? 2 : 0, ib = bgr ? 0 : 2;
  // Luma weights with the 1/255 folded in.
  const float wr = kGreyR / 255.0f, wg = kGreyG / 255.0f, wb = kGreyB / 255.0f;
  auto luma = [&](const uint8_t* px) {
    return wr * static_cast<float>(px[ir]) + wg * static_cast<float>(px[1]) + wb * static_cast<float>(px[ib]);
  };
  if (width == out_w && height == out_h) {
    for (int y = y_begin; y < y_end; ++y) {
      const uint8_t* src = image + static_cast<std::ptrdiff_t>(y) * stride;
      float* dst = grey + static_cast<std::ptrdiff_t>(y) * out_w;
      for (int x = 0; x < out_w; ++x) dst[x] = luma(src + 3 * x);
    }
    return;
  }
  const float sy = detail::bilinear_scale(height, out_h, false);
  const float sx = detail::bilinear_scale(width, out_w, false);
  for (int y = y_begin; y < y_end; ++y) {
    const detail::LinearTap ty = detail::bilinear_tap(sy, y, height, out_h, false);
    const uint8_t* r0 = image + static_cast<std::ptrdiff_t>(ty.i0) * stride;
    const uint8_t* r1 = image + static_cast<std::ptrdiff_t>(ty.i1) * stride;
    float* dst = grey + static_cast<std::ptrdiff_t>(y) * out_w;
    for (int x = 0; x < out_w; ++x) {
      const detail::LinearTap tx = detail::bilinear_tap(sx, x, width, out_w, false);
      const std::ptrdiff_t o0 = static_cast<std::ptrdiff_t>(tx.i0) * 3;
      const std::ptrdiff_t o1 = static_cast<std::ptrdiff_t>(tx.i1) * 3;
      // Luma of the four taps, then the bilinear blend (luma is linear, so this equals the luma
      // of the resized RGB up to rounding).
      dst[x] = (luma(r0 + o0) * tx.w0 + luma(r0 + o1) * tx.w1) * ty.w0 +
               (luma(r1 + o0) * tx.w0 + luma(r1 + o1) * tx.w1) * ty.w1;
    }
  }
}

bool sample_bilinear(const float* map, int width, int height, float x, float y, float* out) {
  // NaN fails both comparisons: refused like an out-of-image position.
  if (!(x >= 0.0f && y >= 0.0f && x <= static_cast<float>(width - 1) && y <= static_cast<float>(height - 1)))
    return false;
  int x0 = static_cast<int>(x), y0 = static_cast<int>(y);  // x, y >= 0: truncation is floor
  if (x0 > width - 2) x0 = width > 1 ? width - 2 : 0;
  if (y0 > height - 2) y0 = height > 1 ? height - 2 : 0;
  const int x1 = width > 1 ? x0 + 1 : x0, y1 = height > 1 ? y0 + 1 : y0;
  const float ax = x - static_cast<float>(x0), ay = y - static_cast<float>(y0);
  const float* r0 = map + static_cast<std::ptrdiff_t>(y0) * width;
  const float* r1 = map + static_cast<std::ptrdiff_t>(y1) * width;
  const float top = r0[x0] * (1.0f - ax) + r0[x1] * ax;
  const float bottom = r1[x0] * (1.0f - ax) + r1[x1] * ax;
  *out = top * (1.0f - ay) + bottom * ay;
  return true;
}

void axis_angle_to_rotation(double rx, double ry, double rz, double R[9]) {
  const double theta = std::sqrt(rx * rx + ry * ry + rz * rz);
  // sin(t)/t and (1-cos(t))/t^2, by series near 0 where the closed forms lose precision.
  const double a = theta < 1e-4 ? 1.0 - theta * theta / 6.0 : std::sin(theta) / theta;
  const double b = theta < 1e-4 ? 0.5 - theta * theta / 24.0 : (1.0 - std::cos(theta)) / (theta * theta);
  const double K[3][3] = {{0, -rz, ry}, {rz, 0, -rx}, {-ry, rx, 0}};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double kk = 0;
      for (int l = 0; l < 3; ++l) kk += K[i][l] * K[l][j];
      R[3 * i + j] = (i == j ? 1.0 : 0.0) + a * K[i][j] + b * kk;
    }
}

void pose6_to_matrix(const float pose6[6], float out[12]) {
  double R[9];
  axis_angle_to_rotation(pose6[0], pose6[1], pose6[2], R);
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) out[4 * i + j] = static_cast<float>(R[3 * i + j]);
    out[4 * i + 3] = pose6[3 + i];
  }
}

namespace {

// The bilinear sample of two maps of the same size at one position (sample_bilinear's rule).
inline bool sample_two(const float* m0, const float* m1, int width, int height, float x, float y, float* v0,
                       float* v1) {
  if (!(x >= 0.0f && y >= 0.0f && x <= static_cast<float>(width - 1) && y <= static_cast<float>(height - 1)))
    return false;
  int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
  if (x0 > width - 2) x0 = width > 1 ? width - 2 : 0;
  if (y0 > height - 2) y0 = height > 1 ? height - 2 : 0;
  const int dx = width > 1 ? 1 : 0;
  const std::ptrdiff_t dy = height > 1 ? width : 0;
  const float ax = x - static_cast<float>(x0), ay = y - static_cast<float>(y0);
  const std::ptrdiff_t o = static_cast<std::ptrdiff_t>(y0) * width + x0;
  const float top0 = m0[o] * (1.0f - ax) + m0[o + dx] * ax, bot0 = m0[o + dy] * (1.0f - ax) + m0[o + dy + dx] * ax;
  const float top1 = m1[o] * (1.0f - ax) + m1[o + dx] * ax, bot1 = m1[o + dy] * (1.0f - ax) + m1[o + dy + dx] * ax;
  *v0 = top0 * (1.0f - ay) + bot0 * ay;
  *v1 = top1 * (1.0f - ay) + bot1 * ay;
  return true;
}

}  // namespace

void self_check_rows(const SelfCheckArgs& a, int y_begin, int y_end) {
  const int w = a.width, h = a.height;
  const float* T = a.pose;
  const float inv_fx = 1.0f / a.fx, inv_fy = 1.0f / a.fy;
  const float inv_tau = 1.0f / a.photo_tau;
  for (int y = y_begin; y < y_end; ++y) {
    double valid = 0, score = 0, photo = 0, ddiff = 0, consistent = 0;
    const float ry = (static_cast<float>(y) - a.cy) * inv_fy;
    const std::ptrdiff_t row = static_cast<std::ptrdiff_t>(y) * w;
    for (int x = 0; x < w; ++x) {
      float conf = 0.0f;
      const float d = a.depth[row + x];
      if (d > 0.0f && std::isfinite(d)) {
        // Lift with the current depth, move into the previous camera, project.
        const float X = (static_cast<float>(x) - a.cx) * inv_fx * d, Y = ry * d, Z = d;
        const float px = T[0] * X + T[1] * Y + T[2] * Z + T[3];
        const float py = T[4] * X + T[5] * Y + T[6] * Z + T[7];
        const float pz = T[8] * X + T[9] * Y + T[10] * Z + T[11];
        float dp = 0.0f, gp = 0.0f;
        if (pz > kSelfCheckMinZ) {
          const float iz = 1.0f / pz;
          const float u = a.fx * px * iz + a.cx, v = a.fy * py * iz + a.cy;
          if (sample_two(a.prev_depth, a.prev_grey, w, h, u, v, &dp, &gp) && dp > 0.0f) {
            // D^' = pz (the point's depth seen from the previous camera), D' = dp (the previous
            // depth map there): D_diff = |D^' - D'| / (D^' + D') in [0, 1).
            const float dd = std::fabs(pz - dp) / (pz + dp);
            const float e = std::fabs(a.grey[row + x] - gp);
            const float agree = std::fmax(0.0f, 1.0f - e * inv_tau);
            valid += 1;
            photo += e;
            ddiff += dd;
            if (dd < a.max_ddiff) {
              consistent += 1;
              score += agree;
            }
            conf = 1.0f - dd;
          }
        }
      }
      if (a.confidence) a.confidence[row + x] = conf;
    }
    double* s = a.row_stats + static_cast<std::ptrdiff_t>(y) * kSelfCheckRowStats;
    s[0] = valid;
    s[1] = score;
    s[2] = photo;
    s[3] = ddiff;
    s[4] = consistent;
  }
  (void)h;
}

SelfCheckScore self_check_reduce(const double* row_stats, int width, int height) {
  double sum[kSelfCheckRowStats] = {0, 0, 0, 0, 0};
  for (int y = 0; y < height; ++y)
    for (int k = 0; k < kSelfCheckRowStats; ++k) sum[k] += row_stats[static_cast<std::ptrdiff_t>(y) * kSelfCheckRowStats + k];
  const double pixels = static_cast<double>(width) * height;
  SelfCheckScore s;
  s.quality = pixels > 0 ? static_cast<float>(sum[1] / pixels) : 0.0f;
  s.valid_fraction = pixels > 0 ? static_cast<float>(sum[0] / pixels) : 0.0f;
  s.photometric = sum[0] > 0 ? static_cast<float>(sum[2] / sum[0]) : 0.0f;
  s.ddiff = sum[0] > 0 ? static_cast<float>(sum[3] / sum[0]) : 0.0f;
  s.consistent_fraction = sum[0] > 0 ? static_cast<float>(sum[4] / sum[0]) : 0.0f;
  return s;
}

}  // namespace dvo::kernels::ref
