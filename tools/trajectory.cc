#include "trajectory.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "common/tum.h"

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

namespace dvo::tools {

Mat4 inverse_rigid(const Mat4& t) {
  Mat4 r = identity4();
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r[4 * i + j] = t[4 * j + i];
  for (int i = 0; i < 3; ++i) r[4 * i + 3] = -(r[4 * i] * t[3] + r[4 * i + 1] * t[7] + r[4 * i + 2] * t[11]);
  return r;
}

Mat4 pose_from_quaternion(double tx, double ty, double tz, double qx, double qy, double qz, double qw) {
  const double n = std::sqrt(qx * qx + qy * qy + qz * qz + qw * qw);
  const double x = qx / n, y = qy / n, z = qz / n, w = qw / n;
  return {1 - 2 * (y * y + z * z), 2 * (x * y - z * w),     2 * (x * z + y * w),     tx,
          2 * (x * y + z * w),     1 - 2 * (x * x + z * z), 2 * (y * z - x * w),     ty,
          2 * (x * z - y * w),     2 * (y * z + x * w),     1 - 2 * (x * x + y * y), tz,
          0,                       0,                       0,                       1};
}

bool read_trajectory(const std::string& path, std::vector<double>* stamps, std::vector<Mat4>* poses,
                     std::string* format, std::string* error) {
  stamps->clear();
  poses->clear();
  format->clear();
  const bool read = for_each_data_line(
      path,
      [&](int line_number, const std::string& text) {
        double v[13];
        int n = 0;
        char* end = nullptr;
        for (const char* q = text.c_str(); n < 13; q = end) {
          const double x = std::strtod(q, &end);
          if (end == q) break;
          v[n++] = x;
        }
        const std::string where = path + ":" + std::to_string(line_number) + ": ";
        if (format->empty()) {  // the first data line says which format the file is in
          if (n == 8) *format = "tum";
          else if (n == 12) *format = "kitti";
          else {
            *error = where + "expected 8 (TUM) or 12 (KITTI) numbers, found " + std::to_string(n);
            return false;
          }
        }
        if ((*format == "tum" && n != 8) || (*format == "kitti" && n != 12)) {
          *error = where + "wrong number of values for the " + *format + " format";
          return false;
        }
        if (*format == "tum") {
          stamps->push_back(v[0]);
          poses->push_back(pose_from_quaternion(v[1], v[2], v[3], v[4], v[5], v[6], v[7]));
        } else {
          Mat4 m = identity4();
          for (int i = 0; i < 12; ++i) m[i] = v[i];
          stamps->push_back(static_cast<double>(poses->size()));
          poses->push_back(m);
        }
        return true;
      },
      error);
  if (read && poses->empty()) *error = path + ": no poses";
  return read && !poses->empty();
}

std::vector<int> associate(const std::vector<double>& a, const std::vector<double>& b, double max_dt) {
  struct Candidate {
    double dt;
    int i, j;
  };
  std::vector<Candidate> cand;
  // b sorted copy of indices for a window search
  std::vector<int> order(b.size());
  for (std::size_t j = 0; j < b.size(); ++j) order[j] = static_cast<int>(j);
  std::sort(order.begin(), order.end(), [&](int x, int y) { return b[x] < b[y] || (b[x] == b[y] && x < y); });
  for (std::size_t i = 0; i < a.size(); ++i) {
    auto lo = std::lower_bound(order.begin(), order.end(), a[i] - max_dt, [&](int j, double v) { return b[j] < v; });
    for (auto it = lo; it != order.end() && b[*it] <= a[i] + max_dt; ++it) {
      const double dt = std::fabs(a[i] - b[*it]);
      if (dt < max_dt) cand.push_back({dt, static_cast<int>(i), *it});
    }
  }
  std::sort(cand.begin(), cand.end(), [](const Candidate& x, const Candidate& y) {
    if (x.dt != y.dt) return x.dt < y.dt;
    if (x.i != y.i) return x.i < y.i;
    return x.j < y.j;
  });
  std::vector<int> match(a.size(), -1);
  std::vector<char> used(b.size(), 0);
  for (const Candidate& c : cand) {
    if (match[c.i] >= 0 || used[c.j]) continue;
    match[c.i] = c.j;
    used[c.j] = 1;
  }
  return match;
}

}  // namespace dvo::tools
