#include "trajectory.h"

#include <cmath>
#include <cstdio>

namespace dvo::tools {

Mat4 identity4() { return {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}; }

Mat4 multiply4(const Mat4& a, const Mat4& b) {
  Mat4 c{};
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j)
      for (int k = 0; k < 4; ++k) c[4 * i + j] += a[4 * i + k] * b[4 * k + j];
  return c;
}

std::array<double, 4> rotation_to_quaternion(const Mat4& t) {
  const double m00 = t[0], m01 = t[1], m02 = t[2], m10 = t[4], m11 = t[5], m12 = t[6], m20 = t[8], m21 = t[9],
               m22 = t[10];
  const double trace = m00 + m11 + m22;
  double x, y, z, w;
  // Branch on the largest diagonal term so the square root never sees a tiny argument.
  if (trace > 0) {
    const double s = 2.0 * std::sqrt(1.0 + trace);
    w = 0.25 * s;
    x = (m21 - m12) / s;
    y = (m02 - m20) / s;
    z = (m10 - m01) / s;
  } else if (m00 > m11 && m00 > m22) {
    const double s = 2.0 * std::sqrt(1.0 + m00 - m11 - m22);
    w = (m21 - m12) / s;
    x = 0.25 * s;
    y = (m01 + m10) / s;
    z = (m02 + m20) / s;
  } else if (m11 > m22) {
    const double s = 2.0 * std::sqrt(1.0 + m11 - m00 - m22);
    w = (m02 - m20) / s;
    x = (m01 + m10) / s;
    y = 0.25 * s;
    z = (m12 + m21) / s;
  } else {
    const double s = 2.0 * std::sqrt(1.0 + m22 - m00 - m11);
    w = (m10 - m01) / s;
    x = (m02 + m20) / s;
    y = (m12 + m21) / s;
    z = 0.25 * s;
  }
  const double n = std::sqrt(x * x + y * y + z * z + w * w);
  const double sign = w < 0 ? -1.0 : 1.0;
  return {sign * x / n, sign * y / n, sign * z / n, sign * w / n};
}

void Trajectory::push(double timestamp, const float rel[16]) {
  Mat4 r;
  for (int i = 0; i < 16; ++i) r[i] = rel[i];
  poses_.push_back(poses_.empty() ? identity4() : multiply4(poses_.back(), r));
  stamps_.push_back(timestamp);
}

bool Trajectory::write_tum(const std::string& path) const {
  FILE* f = std::fopen(path.c_str(), "w");
  if (!f) return false;
  std::fprintf(f, "# timestamp tx ty tz qx qy qz qw (camera-to-world, world = first camera)\n");
  for (std::size_t i = 0; i < poses_.size(); ++i) {
    const Mat4& p = poses_[i];
    const auto q = rotation_to_quaternion(p);
    std::fprintf(f, "%.6f %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", stamps_[i], p[3], p[7], p[11], q[0], q[1], q[2],
                 q[3]);
  }
  return std::fclose(f) == 0;
}

}  // namespace dvo::tools
