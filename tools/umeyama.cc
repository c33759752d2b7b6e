#include "umeyama.h"

#include <Eigen/Dense>

namespace dvo::tools {

Vec3 Sim3::apply(const Vec3& p) const {
  Vec3 q;
  for (int i = 0; i < 3; ++i) q[i] = s * (R[3 * i] * p[0] + R[3 * i + 1] * p[1] + R[3 * i + 2] * p[2]) + t[i];
  return q;
}

bool umeyama(const std::vector<Vec3>& src, const std::vector<Vec3>& dst, bool with_scale, Sim3* out) {
  const std::size_t n = src.size();
  if (n == 0 || dst.size() != n) return false;
  Eigen::Vector3d mu_s = Eigen::Vector3d::Zero(), mu_d = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    mu_s += Eigen::Vector3d(src[i][0], src[i][1], src[i][2]);
    mu_d += Eigen::Vector3d(dst[i][0], dst[i][1], dst[i][2]);
  }
  mu_s /= double(n);
  mu_d /= double(n);
  double var_s = 0;
  Eigen::Matrix3d sigma = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d a = Eigen::Vector3d(src[i][0], src[i][1], src[i][2]) - mu_s;
    const Eigen::Vector3d b = Eigen::Vector3d(dst[i][0], dst[i][1], dst[i][2]) - mu_d;
    var_s += a.squaredNorm();
    sigma += b * a.transpose();
  }
  var_s /= double(n);
  sigma /= double(n);
  Sim3 r;
  if (var_s < 1e-24) {
    r.s = with_scale ? 0.0 : 1.0;
    const Eigen::Vector3d t = with_scale ? mu_d : Eigen::Vector3d(mu_d - mu_s);
    r.t = {t[0], t[1], t[2]};
    *out = r;
    return true;
  }
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(sigma, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d U = svd.matrixU(), V = svd.matrixV();
  Eigen::Vector3d S(1, 1, 1);
  if (U.determinant() * V.determinant() < 0) S[2] = -1;
  const Eigen::Matrix3d R = U * S.asDiagonal() * V.transpose();
  const double s = with_scale ? svd.singularValues().dot(S) / var_s : 1.0;
  const Eigen::Vector3d t = mu_d - s * R * mu_s;
  r.s = s;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r.R[3 * i + j] = R(i, j);
  r.t = {t[0], t[1], t[2]};
  *out = r;
  return true;
}

}  // namespace dvo::tools
