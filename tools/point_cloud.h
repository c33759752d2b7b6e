// Point clouds from depth maps (dvo_run --cloud): each pixel's depth back-projected through the
// pinhole intrinsics, moved into the world by the camera's pose, coloured by the image, written as
// binary little-endian PLY (x y z float, red green blue uchar), which MeshLab, CloudCompare and
// Open3D read. Optionally merged on a voxel grid (one averaged point per occupied voxel).
#pragma once

#include <opencv2/core.hpp>

#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

#include "common/intrinsics.h"
#include "trajectory.h"

namespace dvo::tools {

struct CloudPoint {
  float x, y, z;
  uint8_t r, g, b;
};

// The points of one depth map: depth float [h][w] (0 or non-finite: no point), bgr 8-bit [h][w]
// (the colours), k at that resolution (pixel centres at integer coordinates), world_from_camera
// the camera-to-world pose.
std::vector<CloudPoint> back_project(const cv::Mat& depth, const cv::Mat& bgr, const Intrinsics& k,
                                     const Mat4& world_from_camera);

bool write_ply(const std::string& path, const std::vector<CloudPoint>& points, const std::string& comment,
               std::string* error);

// A cloud accumulated over frames; voxel > 0 keeps one point per voxel of that edge (in the
// depth's units): the mean of its points' positions and colours, voxels in first-seen order.
class PointCloud {
 public:
  explicit PointCloud(double voxel = 0) : voxel_(voxel) {}
  void add(const std::vector<CloudPoint>& points);
  std::vector<CloudPoint> points() const;
  std::size_t size() const { return voxel_ > 0 ? cells_.size() : raw_.size(); }

 private:
  struct Cell {
    double x = 0, y = 0, z = 0, r = 0, g = 0, b = 0;
    long n = 0;
  };
  double voxel_;
  std::vector<CloudPoint> raw_;
  std::vector<Cell> cells_;
  std::unordered_map<uint64_t, std::size_t> index_;  // voxel key -> cells_
};

}  // namespace dvo::tools
