#include "visp.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "dataset.h"

namespace fs = std::filesystem;

namespace dvo::tools {

// ---- formats --------------------------------------------------------------------------------

namespace {

// The text between <tag> and </tag> inside `block`, or false.
bool xml_value(const std::string& block, const std::string& tag, double* v) {
  const std::string open = "<" + tag + ">", close = "</" + tag + ">";
  const std::size_t a = block.find(open);
  if (a == std::string::npos) return false;
  const std::size_t b = block.find(close, a);
  if (b == std::string::npos) return false;
  const std::string text = block.substr(a + open.size(), b - a - open.size());
  char* end = nullptr;
  *v = std::strtod(text.c_str(), &end);
  while (end && *end && std::isspace(static_cast<unsigned char>(*end))) ++end;
  return end != text.c_str() && end && *end == '\0' && std::isfinite(*v);
}

std::string read_text(const std::string& path, std::string* error) {
  std::ifstream in(path);
  if (!in) {
    *error = "cannot open " + path;
    return {};
  }
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

uint32_t le32(const unsigned char* p) { return p[0] | (p[1] << 8) | (p[2] << 16) | (uint32_t(p[3]) << 24); }

}  // namespace

bool read_visp_camera_xml(const std::string& path, Intrinsics* out, std::string* error) {
  const std::string text = read_text(path, error);
  if (text.empty()) {
    if (error->empty()) *error = path + " is empty";
    return false;
  }
  const std::size_t a = text.find("<camera>"), b = text.find("</camera>");
  if (a == std::string::npos || b == std::string::npos || b < a) {
    *error = path + ": no <camera> element";
    return false;
  }
  const std::string block = text.substr(a, b - a);
  Intrinsics k;
  if (!xml_value(block, "px", &k.fx) || !xml_value(block, "py", &k.fy) || !xml_value(block, "u0", &k.cx) ||
      !xml_value(block, "v0", &k.cy) || !k.valid()) {
    *error = path + ": <camera> needs numbers <px> and <py> (> 0), <u0> and <v0>";
    return false;
  }
  *out = k;
  return true;
}

bool read_matrix4(const std::string& path, Mat4* out, std::string* error) {
  std::ifstream in(path);
  if (!in) {
    *error = "cannot open " + path;
    return false;
  }
  Mat4 m;
  for (double& v : m)
    if (!(in >> v) || !std::isfinite(v)) {
      *error = path + ": expected 16 numbers (a 4x4 matrix, row-major)";
      return false;
    }
  *out = m;
  return true;
}

bool read_visp_depth_bin(const std::string& path, cv::Mat* out, std::string* error) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    *error = "cannot open the depth map " + path;
    return false;
  }
  unsigned char head[8];
  in.read(reinterpret_cast<char*>(head), 8);
  const uint32_t h = le32(head), w = le32(head + 4);
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  if (!in || h == 0 || w == 0 || h > 16384 || w > 16384 || size != std::streamoff(8 + 2 * std::uint64_t(w) * h)) {
    *error = path + ": not a ViSP depth map (uint32 height, uint32 width, then height x width uint16; " +
             std::to_string(size) + " bytes)";
    return false;
  }
  std::vector<unsigned char> data(std::size_t(w) * h * 2);
  in.seekg(8);
  in.read(reinterpret_cast<char*>(data.data()), std::streamsize(data.size()));
  if (!in) {
    *error = "cannot read " + path;
    return false;
  }
  cv::Mat m(int(h), int(w), CV_16U);
  for (uint32_t y = 0; y < h; ++y) {
    uint16_t* row = m.ptr<uint16_t>(int(y));
    const unsigned char* p = data.data() + std::size_t(y) * w * 2;
    for (uint32_t x = 0; x < w; ++x) row[x] = static_cast<uint16_t>(p[2 * x] | (p[2 * x + 1] << 8));
  }
  *out = m;
  return true;
}

cv::Mat align_depth_to_color(const cv::Mat& raw, const DepthAlignment& a) {
  CV_Assert(raw.type() == CV_16U);
  constexpr double kOverlap = 1e-6;  // pixels: touching is not overlapping
  const Intrinsics& kd = a.depth;
  const Intrinsics& kc = a.color;
  const InverseBrownConrady& d = a.depth_model;
  const Mat4& T = a.color_from_depth;
  cv::Mat out(kc.height, kc.width, CV_32F, cv::Scalar(0));
  // The ray of depth pixel coordinates (u, v), z = 1.
  auto ray = [&](double u, double v, double* rx, double* ry) {
    const double x = (u - kd.cx) / kd.fx, y = (v - kd.cy) / kd.fy;
    const double r2 = x * x + y * y, f = 1 + d.k1 * r2 + d.k2 * r2 * r2 + d.k3 * r2 * r2 * r2;
    *rx = x * f + 2 * d.p1 * x * y + d.p2 * (r2 + 2 * x * x);
    *ry = y * f + 2 * d.p2 * x * y + d.p1 * (r2 + 2 * y * y);
  };
  // Moves the point z (rx, ry, 1) into the colour camera: its colour pixel and depth.
  auto project = [&](double rx, double ry, double z, double* u, double* v, double* zc) {
    const double X = rx * z, Y = ry * z;
    const double xc = T[0] * X + T[1] * Y + T[2] * z + T[3];
    const double yc = T[4] * X + T[5] * Y + T[6] * z + T[7];
    *zc = T[8] * X + T[9] * Y + T[10] * z + T[11];
    *u = kc.fx * xc / *zc + kc.cx;
    *v = kc.fy * yc / *zc + kc.cy;
  };
  for (int y = 0; y < raw.rows; ++y) {
    const uint16_t* row = raw.ptr<uint16_t>(y);
    for (int x = 0; x < raw.cols; ++x) {
      if (row[x] == 0) continue;
      const double z = row[x] * a.unit;
      double u0 = 1e30, u1 = -1e30, v0 = 1e30, v1 = -1e30, zc = 0, uc = 0, vc = 0, rx, ry;
      bool in_front = true;
      for (int c = 0; c < 4; ++c) {
        ray(x + ((c & 1) ? 0.5 : -0.5), y + ((c & 2) ? 0.5 : -0.5), &rx, &ry);
        double u, v, zz;
        project(rx, ry, z, &u, &v, &zz);
        in_front = in_front && zz > 1e-6;
        u0 = std::min(u0, u);
        u1 = std::max(u1, u);
        v0 = std::min(v0, v);
        v1 = std::max(v1, v);
      }
      ray(x, y, &rx, &ry);
      project(rx, ry, z, &uc, &vc, &zc);
      if (!in_front || !(zc > 1e-6)) continue;
      // The image pixels [x - 0.5, x + 0.5] that overlap the box by more than kOverlap.
      int xa = static_cast<int>(std::floor(u0 - 0.5 + kOverlap)) + 1;
      int xb = static_cast<int>(std::ceil(u1 + 0.5 - kOverlap)) - 1;
      int ya = static_cast<int>(std::floor(v0 - 0.5 + kOverlap)) + 1;
      int yb = static_cast<int>(std::ceil(v1 + 0.5 - kOverlap)) - 1;
      xa = std::max(xa, 0);
      ya = std::max(ya, 0);
      xb = std::min(xb, kc.width - 1);
      yb = std::min(yb, kc.height - 1);
      const float zf = static_cast<float>(zc);
      for (int yy = ya; yy <= yb; ++yy) {
        float* o = out.ptr<float>(yy);
        for (int xx = xa; xx <= xb; ++xx)
          if (o[xx] == 0 || zf < o[xx]) o[xx] = zf;
      }
    }
  }
  return out;
}

double depth_edge_distance(const cv::Mat& grey, const cv::Mat& depth, cv::Mat* depth_edges, cv::Mat* image_edges) {
  CV_Assert(grey.type() == CV_8U && depth.type() == CV_32F && grey.size() == depth.size());
  cv::Mat de(depth.size(), CV_8U, cv::Scalar(0)), ie;
  const int dx[4] = {1, -1, 0, 0}, dy[4] = {0, 0, 1, -1};
  for (int y = 0; y < depth.rows; ++y)
    for (int x = 0; x < depth.cols; ++x) {
      const float d = depth.at<float>(y, x);
      if (!(d > 0)) continue;
      for (int k = 0; k < 4; ++k) {
        const int u = x + dx[k], v = y + dy[k];
        if (u < 0 || v < 0 || u >= depth.cols || v >= depth.rows) continue;
        const float e = depth.at<float>(v, u);
        if (!(e > 0) || e > d * 1.03f) de.at<uint8_t>(y, x) = 255;
      }
    }
  cv::Canny(grey, ie, 50, 150);
  cv::Mat dist;
  cv::distanceTransform(255 - ie, dist, cv::DIST_L2, 3);
  std::vector<double> v;
  for (int y = 0; y < de.rows; ++y)
    for (int x = 0; x < de.cols; ++x)
      if (de.at<uint8_t>(y, x)) v.push_back(dist.at<float>(y, x));
  if (depth_edges) *depth_edges = de;
  if (image_edges) *image_edges = ie;
  if (v.empty()) return NAN;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

// ---- the sequences --------------------------------------------------------------------------

namespace {

// Calibrations that come from ViSP's sources rather than the package's files (docs/EVALUATION.md).
// cube/: ViSP's example/pose-estimation/poseVirtualVS.cpp, the pose of this sequence's four dots.
const Intrinsics kCubeCamera{600, 600, 192, 144, 384, 288};
// The SR300's depth unit and its depth camera's inverse Brown-Conrady coefficients, as ViSP's
// castel test reads mbt-depth/castel (modules/tracker/mbt/test/.../testGenericTrackerDepth.cpp).
constexpr double kCastelDepthUnit = 0.000124986647;
const InverseBrownConrady kCastelDepthModel{0.165056542, -0.0508309528, 0.00435937941, 0.00541406544, 0.250085592};
// Castle-simu: Blender's depth as uint16 z * 32768, the depth camera 5 cm to the left of the
// image camera (depth_M_color = translation (-0.05, 0, 0)), as ViSP's tests of the sequence read it.
constexpr double kSimuDepthUnit = 0.000030518;

std::string numbered(const fs::path& root, const char* pattern, int i) {
  char name[256];
  std::snprintf(name, sizeof(name), pattern, i);
  return (root / name).string();
}

// Frames first .. first + count - 1 of a printf pattern, all of which must exist.
bool add_frames(const fs::path& root, const char* pattern, int first, int count, Sequence* s, std::string* error) {
  for (int i = first; i < first + count; ++i) {
    Frame f;
    f.image = numbered(root, pattern, i);
    f.stamp = (i - first) / 30.0;
    if (!fs::exists(f.image)) {
      *error = "no " + f.image + " (is visp-images-data installed? docs/EVALUATION.md, \"Real cameras (ViSP)\")";
      return false;
    }
    s->frames.push_back(f);
  }
  return true;
}

bool add_depth(const fs::path& root, const char* pattern, int first, Sequence* s, std::string* error) {
  for (std::size_t i = 0; i < s->frames.size(); ++i) {
    s->frames[i].gt_depth = numbered(root, pattern, first + static_cast<int>(i));
    if (!fs::exists(s->frames[i].gt_depth)) {
      *error = "no " + s->frames[i].gt_depth;
      return false;
    }
  }
  s->depth_format = DepthFormat::VispBin;
  s->depth_scale = 1.0 / s->alignment.unit;
  return true;
}

// The image size of the first frame, for the intrinsics' resolution.
bool image_size(const Sequence& s, int* w, int* h, std::string* error) {
  const cv::Mat img = cv::imread(s.frames[0].image, cv::IMREAD_GRAYSCALE);
  if (img.empty()) {
    *error = "cannot read " + s.frames[0].image;
    return false;
  }
  *w = img.cols;
  *h = img.rows;
  return true;
}

bool xml_camera(const fs::path& xml, const Sequence& s, Intrinsics* k, std::string* error) {
  if (!read_visp_camera_xml(xml.string(), k, error)) return false;
  return image_size(s, &k->width, &k->height, error);
}

void whole(Sequence* s, const char* name, bool still) {
  s->segments.push_back({name, 0, static_cast<long>(s->frames.size()) - 1, still});
}

bool load_still(const fs::path& root, const char* pattern, int first, int count, const fs::path& xml, Sequence* s,
                std::string* error) {
  if (!add_frames(root, pattern, first, count, s, error)) return false;
  if (xml.empty()) {
    s->intrinsics = kCubeCamera;
    s->intrinsics_source = "assumed: cube/'s camera (ViSP's poseVirtualVS example), same 384x288 grabber";
  } else {
    if (!xml_camera(xml, *s, &s->intrinsics, error)) return false;
    s->intrinsics_source = xml.string();
  }
  whole(s, "still", true);
  return true;
}

bool load_cube(const fs::path& root, Sequence* s, std::string* error) {
  if (!add_frames(root, "cube/image.%04d.pgm", 0, 80, s, error)) return false;
  s->intrinsics = kCubeCamera;
  s->intrinsics_source = "ViSP's example/pose-estimation/poseVirtualVS.cpp (px = py = 600, u0 = 192, v0 = 144)";
  // Measured on the frames (mean absolute difference of consecutive frames: 1.4 grey levels on the
  // still steps, 4 to 31 on the moving ones; docs/EVALUATION.md).
  s->segments = {{"still (frames 0-16)", 0, 16, true}, {"moving (frames 16-70)", 16, 70, false},
                 {"still (frames 70-79)", 70, 79, true}};
  return true;
}

bool load_castel(const fs::path& root, Sequence* s, std::string* error) {
  const fs::path dir = root / "mbt-depth" / "castel";
  if (!add_frames(dir, "castel/image_%04d.pgm", 0, 30, s, error)) return false;
  DepthAlignment& a = s->alignment;
  Mat4 depth_from_color;
  if (!xml_camera(dir / "chateau.xml", *s, &a.color, error) ||
      !read_visp_camera_xml((dir / "chateau_depth.xml").string(), &a.depth, error) ||
      !read_matrix4((dir / "depth_M_color.txt").string(), &depth_from_color, error))
    return false;
  a.depth_model = kCastelDepthModel;
  a.color_from_depth = inverse_rigid(depth_from_color);  // ViSP's aMb: X_a = aMb X_b
  a.unit = kCastelDepthUnit;
  s->intrinsics = a.color;
  s->intrinsics_source = (dir / "chateau.xml").string();
  if (!add_depth(dir, "castel/depth_image_%04d.bin", 0, s, error)) return false;
  whole(s, "moving slowly (no ground truth)", false);
  return true;
}

bool load_castle_simu(const fs::path& root, Sequence* s, std::string* error) {
  const fs::path dir = root / "mbt-depth" / "Castle-simu";
  if (!add_frames(dir, "Images/Image_%04d.pgm", 1, 40, s, error)) return false;
  DepthAlignment& a = s->alignment;
  if (!xml_camera(dir / "Config" / "chateau.xml", *s, &a.color, error) ||
      !xml_camera(dir / "Config" / "chateau_depth.xml", *s, &a.depth, error))
    return false;
  Mat4 depth_from_color = identity4();
  depth_from_color[3] = -0.05;
  a.color_from_depth = inverse_rigid(depth_from_color);
  a.unit = kSimuDepthUnit;
  s->intrinsics = a.color;
  s->intrinsics_source = (dir / "Config" / "chateau.xml").string();
  if (!add_depth(dir, "Depth/Depth_%04d.bin", 1, s, error)) return false;
  // CameraPose/Camera_NNN.txt is cMo, the object (world) in the camera: camera-to-world is its
  // inverse.
  for (int i = 0; i < 40; ++i) {
    Mat4 cMo;
    if (!read_matrix4(numbered(dir, "CameraPose/Camera_%03d.txt", i + 1), &cMo, error)) return false;
    s->gt_poses.push_back(inverse_rigid(cMo));
    s->gt_stamps.push_back(s->frames[i].stamp);
    s->frames[i].gt_pose = i;
  }
  s->gt_pose_file = (dir / "CameraPose").string();
  s->gt_pose_format = "visp cMo";
  s->association = "index";
  whole(s, "moving (rendered, ground truth)", false);
  return true;
}

}  // namespace

const std::vector<VispSequence>& visp_sequences() {
  static const std::vector<VispSequence> v = {
      {"mbt-cube", "mbt/cube: 218 real frames, 640x480 grey, camera still, a hand moves a cube"},
      {"mire-2", "mire-2: 501 real frames, 384x288 grey, camera still, a hand moves a target box"},
      {"cube", "cube: 80 real frames, 384x288 grey, still (0-16), moving (16-70), still (70-79)"},
      {"castel", "mbt-depth/castel: 30 real frames, 640x480 grey + SR300 depth, the camera moving slowly"},
      {"castle-simu", "mbt-depth/Castle-simu: 40 rendered (Blender) frames, 640x480 grey + depth + poses"},
  };
  return v;
}

bool load_visp(const DatasetOptions& o, Sequence* s, std::string* error) {
  const fs::path root(o.input);
  const std::string& q = o.sequence;
  for (const VispSequence& v : visp_sequences())
    if (q == v.name) s->note = v.what;
  if (q == "mbt-cube") return load_still(root, "mbt/cube/image%04d.pgm", 0, 218, root / "mbt" / "cube.xml", s, error);
  if (q == "mire-2") return load_still(root, "mire-2/image.%04d.pgm", 1, 501, fs::path(), s, error);
  if (q == "cube") return load_cube(root, s, error);
  if (q == "castel") return load_castel(root, s, error);
  if (q == "castle-simu") return load_castle_simu(root, s, error);
  std::string names;
  for (const VispSequence& v : visp_sequences()) names += std::string(names.empty() ? "" : ", ") + v.name;
  *error = "--dataset visp needs --sequence NAME (" + names + ")" + (q.empty() ? "" : ", not '" + q + "'");
  return false;
}

}  // namespace dvo::tools
