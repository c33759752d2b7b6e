#include "point_cloud.h"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>

namespace dvo::tools {

std::vector<CloudPoint> back_project(const cv::Mat& depth, const cv::Mat& bgr, const Intrinsics& k,
                                     const Mat4& T) {
  std::vector<CloudPoint> out;
  out.reserve(depth.total());
  for (int v = 0; v < depth.rows; ++v) {
    const float* d = depth.ptr<float>(v);
    const cv::Vec3b* c = bgr.ptr<cv::Vec3b>(v);
    for (int u = 0; u < depth.cols; ++u) {
      const double z = d[u];
      if (!(std::isfinite(z) && z > 0)) continue;
      const double x = (u - k.cx) / k.fx * z, y = (v - k.cy) / k.fy * z;
      CloudPoint p;
      p.x = static_cast<float>(T[0] * x + T[1] * y + T[2] * z + T[3]);
      p.y = static_cast<float>(T[4] * x + T[5] * y + T[6] * z + T[7]);
      p.z = static_cast<float>(T[8] * x + T[9] * y + T[10] * z + T[11]);
      p.r = c[u][2];
      p.g = c[u][1];
      p.b = c[u][0];
      out.push_back(p);
    }
  }
  return out;
}

bool write_ply(const std::string& path, const std::vector<CloudPoint>& points, const std::string& comment,
               std::string* error) {
  std::ofstream f(path, std::ios::binary);
  if (!f) {
    *error = "cannot write " + path;
    return false;
  }
  f << "ply\nformat binary_little_endian 1.0\n";
  if (!comment.empty()) f << "comment " << comment << "\n";
  f << "element vertex " << points.size() << "\n"
    << "property float x\nproperty float y\nproperty float z\n"
    << "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
  // 15 bytes a vertex, packed: the struct may be padded, so field by field (x86-64 and aarch64
  // are little endian, as the header says).
  std::vector<char> buf(points.size() * 15);
  char* o = buf.data();
  for (const CloudPoint& p : points) {
    std::memcpy(o, &p.x, 4);
    std::memcpy(o + 4, &p.y, 4);
    std::memcpy(o + 8, &p.z, 4);
    o[12] = static_cast<char>(p.r);
    o[13] = static_cast<char>(p.g);
    o[14] = static_cast<char>(p.b);
    o += 15;
  }
  f.write(buf.data(), static_cast<std::streamsize>(buf.size()));
  if (!f) {
    *error = "cannot write " + path + " (disk full?)";
    return false;
  }
  return true;
}

void PointCloud::add(const std::vector<CloudPoint>& points) {
  if (voxel_ <= 0) {
    raw_.insert(raw_.end(), points.begin(), points.end());
    return;
  }
  for (const CloudPoint& p : points) {
    // 21 bits a coordinate (+-2^20 voxels): far beyond any room or street at a useful voxel size.
    auto cell = [&](float v) { return static_cast<uint64_t>(static_cast<int64_t>(std::floor(v / voxel_)) + (1 << 20)) & 0x1fffff; };
    const uint64_t key = cell(p.x) | cell(p.y) << 21 | cell(p.z) << 42;
    auto it = index_.find(key);
    if (it == index_.end()) {
      it = index_.emplace(key, cells_.size()).first;
      cells_.emplace_back();
    }
    Cell& c = cells_[it->second];
    c.x += p.x, c.y += p.y, c.z += p.z, c.r += p.r, c.g += p.g, c.b += p.b;
    ++c.n;
  }
}

std::vector<CloudPoint> PointCloud::points() const {
  if (voxel_ <= 0) return raw_;
  std::vector<CloudPoint> out;
  out.reserve(cells_.size());
  for (const Cell& c : cells_) {
    const double n = static_cast<double>(c.n);
    out.push_back({static_cast<float>(c.x / n), static_cast<float>(c.y / n), static_cast<float>(c.z / n),
                   static_cast<uint8_t>(std::lround(c.r / n)), static_cast<uint8_t>(std::lround(c.g / n)),
                   static_cast<uint8_t>(std::lround(c.b / n))});
  }
  return out;
}

}  // namespace dvo::tools
