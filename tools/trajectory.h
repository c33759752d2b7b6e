// Accumulates relative poses T_prev_cur into camera-to-world poses and writes them in the TUM
// RGB-D format (timestamp tx ty tz qx qy qz qw), world = the first camera.
#pragma once

#include <array>
#include <string>
#include <vector>

namespace dvo::tools {

using Mat4 = std::array<double, 16>;  // row-major

Mat4 identity4();
Mat4 multiply4(const Mat4& a, const Mat4& b);
// Unit quaternion (x, y, z, w) of the rotation block of a rigid transform, w >= 0.
std::array<double, 4> rotation_to_quaternion(const Mat4& t);

class Trajectory {
 public:
  // Appends the pose of a new frame given its motion since the previous frame.
  void push(double timestamp, const float relative_row_major[16]);
  const std::vector<Mat4>& poses() const { return poses_; }
  bool write_tum(const std::string& path) const;

 private:
  std::vector<double> stamps_;
  std::vector<Mat4> poses_;
};

}  // namespace dvo::tools
