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

// The inverse of a rigid transform [R | t]: [R^T | -R^T t].
Mat4 inverse_rigid(const Mat4& t);
// Rigid transform of a translation and a unit quaternion (x, y, z, w), normalised first.
Mat4 pose_from_quaternion(double tx, double ty, double tz, double qx, double qy, double qz, double qw);

// Ground-truth trajectories (camera-to-world). TUM RGB-D: 'timestamp tx ty tz qx qy qz qw' lines,
// '#' comments. KITTI odometry: 12 numbers a line (the 3x4 [R | t] row-major), stamps = line index.
// read_trajectory detects the format from the first data line's column count (8 or 12) and says
// which in *format ("tum" or "kitti").
bool read_trajectory(const std::string& path, std::vector<double>* stamps, std::vector<Mat4>* poses,
                     std::string* format, std::string* error);

// Timestamp association as the TUM benchmark's associate.py: every pair (i, j) with |a_i - b_j| <
// max_dt is a candidate; candidates are taken by increasing |a_i - b_j| (ties by i, then j) while
// neither member is taken yet. Returns match[i] = j or -1, for every element of a.
std::vector<int> associate(const std::vector<double>& a, const std::vector<double>& b, double max_dt);

class Trajectory {
 public:
  // Appends the pose of a new frame given its motion since the previous frame.
  void push(double timestamp, const float relative_row_major[16]);
  const std::vector<Mat4>& poses() const { return poses_; }
  const std::vector<double>& stamps() const { return stamps_; }
  bool write_tum(const std::string& path) const;

 private:
  std::vector<double> stamps_;
  std::vector<Mat4> poses_;
};

}  // namespace dvo::tools
