// Least-squares similarity (or rigid) alignment of two point sets: Umeyama, "Least-squares
// estimation of transformation parameters between two point patterns", PAMI 1991.
#pragma once

#include <array>
#include <vector>

namespace dvo::tools {

using Vec3 = std::array<double, 3>;

struct Sim3 {
  double s = 1.0;                                   // scale
  std::array<double, 9> R{1, 0, 0, 0, 1, 0, 0, 0, 1};  // rotation, row-major
  Vec3 t{0, 0, 0};
  Vec3 apply(const Vec3& p) const;  // s R p + t
};

// Finds s, R, t minimising sum_i |dst_i - (s R src_i + t)|^2 (s = 1 when !with_scale).
// With mu, sigma^2 the means and the variance of src (1/n normalised), Sigma = (1/n) sum (dst_i -
// mu_dst)(src_i - mu_src)^T = U D V^T: S = diag(1, 1, det(U) det(V) < 0 ? -1 : 1), R = U S V^T,
// s = tr(D S) / sigma^2, t = mu_dst - s R mu_src. Degenerate source (sigma^2 < 1e-24, e.g. a model
// that never moves): s = 0, R = I, t = mu_dst (the best a constant can do). Returns false when the
// sets differ in size or are empty.
bool umeyama(const std::vector<Vec3>& src, const std::vector<Vec3>& dst, bool with_scale, Sim3* out);

}  // namespace dvo::tools
