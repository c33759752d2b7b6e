#include "dataset.h"

#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "common/tum.h"

namespace fs = std::filesystem;

namespace dvo::tools {
namespace {

bool is_image(const fs::path& p) {
  std::string ext = p.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), ::tolower);
  // The trainer's set (models/crocodvo/images.py, IMAGE_EXTENSIONS), all read by OpenCV.
  for (const char* known : {".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".pnm", ".bmp", ".tif", ".tiff"})
    if (ext == known) return true;
  return false;
}

// A TUM list (rgb.txt, depth.txt) that names at least one file.
bool read_nonempty_list(const fs::path& path, TimedFiles* out, std::string* error) {
  if (!read_timed_file_list(path.string(), out, error)) return false;
  if (!out->files.empty()) return true;
  *error = path.string() + " lists no files";
  return false;
}

bool parse_number(const std::string& s, double* v) {
  if (s.empty()) return false;
  char* end = nullptr;
  *v = std::strtod(s.c_str(), &end);
  return end && *end == '\0';
}

// Known cameras, for the self-check when the layout has no intrinsics file.
bool known_intrinsics(const std::string& dataset, const std::string& input, Intrinsics* k, std::string* source) {
  const std::string p = fs::absolute(input).string();
  auto set = [&](double fx, double fy, double cx, double cy, int w, int h, const char* what) {
    *k = Intrinsics{fx, fy, cx, cy, w, h};
    *source = what;
    return true;
  };
  if (dataset == "tum" || dataset == "bonn") {
    if (p.find("freiburg1") != std::string::npos) return set(517.3, 516.5, 318.6, 255.3, 640, 480, "TUM fr1");
    if (p.find("freiburg2") != std::string::npos) return set(520.9, 521.0, 325.1, 249.7, 640, 480, "TUM fr2");
    if (p.find("freiburg3") != std::string::npos) return set(535.4, 539.2, 320.1, 247.6, 640, 480, "TUM fr3");
    if (dataset == "bonn") return set(542.822841, 542.576870, 315.593520, 237.756098, 640, 480, "Bonn RGB-D");
  }
  if (dataset == "nyu") return set(518.8579, 519.4696, 325.5824, 253.7362, 640, 480, "NYUv2 (Kinect v1)");
  return false;
}

// Ground-truth poses for frames: by timestamp (TUM format and numeric frame stamps) or by index.
bool attach_poses(const std::string& file, bool stamps_are_times, Sequence* s, std::string* error) {
  if (!read_trajectory(file, &s->gt_stamps, &s->gt_poses, &s->gt_pose_format, error)) return false;
  s->gt_pose_file = file;
  if (s->gt_pose_format == "tum" && stamps_are_times) {
    std::vector<double> stamps;
    for (const Frame& f : s->frames) stamps.push_back(f.stamp);
    const std::vector<int> m = associate(stamps, s->gt_stamps, s->max_dt);
    for (std::size_t i = 0; i < m.size(); ++i) s->frames[i].gt_pose = m[i];
    s->association = "timestamp";
    return true;
  }
  if (s->gt_poses.size() != s->frames.size()) {
    *error = file + " has " + std::to_string(s->gt_poses.size()) + " poses for " + std::to_string(s->frames.size()) +
             " frames (matched by index: the counts must agree)";
    return false;
  }
  for (std::size_t i = 0; i < s->frames.size(); ++i) s->frames[i].gt_pose = static_cast<int>(i);
  s->association = "index";
  return true;
}

bool load_tum(const DatasetOptions& o, Sequence* s, std::string* error) {
  const fs::path dir(o.input);
  TimedFiles rgb, depth;
  if (!read_nonempty_list(dir / "rgb.txt", &rgb, error)) return false;
  for (std::size_t i = 0; i < rgb.files.size(); ++i)
    s->frames.push_back(Frame{rgb.files[i], rgb.stamps[i], "", "", -1});
  if (fs::exists(dir / "depth.txt")) {
    if (!read_nonempty_list(dir / "depth.txt", &depth, error)) return false;
    const std::vector<int> m = associate(rgb.stamps, depth.stamps, s->max_dt);
    for (std::size_t i = 0; i < m.size(); ++i)
      if (m[i] >= 0) s->frames[i].gt_depth = depth.files[m[i]];
  }
  const std::string gt = !o.groundtruth.empty() ? o.groundtruth : (dir / "groundtruth.txt").string();
  if (fs::exists(gt) && !attach_poses(gt, true, s, error)) return false;
  return true;
}

bool kitti_image(const fs::path& root, const std::string& folder, int index, const std::string& cam, std::string* out) {
  char name[32];
  for (const char* ext : {".png", ".jpg"}) {
    std::snprintf(name, sizeof(name), "%010d%s", index, ext);
    const fs::path p = root / folder / cam / "data" / name;
    if (fs::exists(p)) {
      *out = p.string();
      return true;
    }
  }
  return false;
}

bool kitti_calib(const fs::path& file, const std::string& cam, Intrinsics* k) {
  std::ifstream in(file);
  if (!in) return false;
  std::string line;
  const std::string suffix = cam.substr(cam.size() - 2);  // "02" / "03"
  bool have_p = false;
  while (std::getline(in, line)) {
    std::istringstream ss(line);
    std::string key;
    ss >> key;
    if (key == "P_rect_" + suffix + ":") {
      double p[12];
      for (double& v : p) ss >> v;
      k->fx = p[0];
      k->cx = p[2];
      k->fy = p[5];
      k->cy = p[6];
      have_p = true;
    } else if (key == "S_rect_" + suffix + ":") {
      double w, h;
      ss >> w >> h;
      k->width = static_cast<int>(std::lround(w));
      k->height = static_cast<int>(std::lround(h));
    }
  }
  return have_p;
}

bool load_kitti(const DatasetOptions& o, Sequence* s, std::string* error) {
  if (o.split.empty()) {
    *error = "--dataset kitti needs --split FILE (lines 'DATE/DRIVE_sync FRAME l|r', Monodepth2's format)";
    return false;
  }
  std::ifstream in(o.split);
  if (!in) {
    *error = "cannot open the split file " + o.split;
    return false;
  }
  const fs::path root(o.input), gt_root(o.gt_depth);
  std::string line;
  int line_index = 0, missing_gt = 0;
  while (std::getline(in, line)) {
    std::istringstream ss(line);
    std::string folder, side = "l";
    int index = 0;
    if (!(ss >> folder >> index)) continue;
    ss >> side;
    const std::string cam = side == "r" ? "image_03" : "image_02";
    Frame f;
    if (!kitti_image(root, folder, index, cam, &f.image)) {
      *error = "split line " + std::to_string(line_index + 1) + ": no image " + (root / folder / cam / "data").string() +
               "/" + std::to_string(index) + " (.png or .jpg, 10 digits)";
      return false;
    }
    kitti_image(root, folder, index - 1, cam, &f.prev_image);
    f.stamp = line_index;
    if (!o.gt_depth.empty()) {
      const std::string drive = fs::path(folder).filename().string();
      char name[32];
      std::snprintf(name, sizeof(name), "%010d.png", index);
      const fs::path tail = fs::path(drive) / "proj_depth" / "groundtruth" / cam / name;
      for (const fs::path& c : {gt_root / tail, gt_root / "train" / tail, gt_root / "val" / tail})
        if (f.gt_depth.empty() && fs::exists(c)) f.gt_depth = c.string();
      std::snprintf(name, sizeof(name), "%06d.png", line_index);
      if (f.gt_depth.empty() && fs::exists(gt_root / name)) f.gt_depth = (gt_root / name).string();
      if (f.gt_depth.empty()) ++missing_gt;
    }
    if (s->frames.empty() && !s->intrinsics.valid()) {
      const fs::path calib = root / fs::path(folder).parent_path() / "calib_cam_to_cam.txt";
      if (kitti_calib(calib, cam, &s->intrinsics)) s->intrinsics_source = calib.string();
    }
    s->frames.push_back(f);
    ++line_index;
  }
  if (s->frames.empty()) {
    *error = "the split file " + o.split + " lists no frames";
    return false;
  }
  if (missing_gt)
    std::fprintf(stderr, "dvo_eval: %d of %zu split frames have no ground-truth depth PNG\n", missing_gt,
                 s->frames.size());
  if (!o.groundtruth.empty() && !attach_poses(o.groundtruth, false, s, error)) return false;
  return true;
}

// nyu, ddad, folder: images in input/rgb (or input), depth PNGs with the same stems.
bool load_folder(const DatasetOptions& o, Sequence* s, std::string* error) {
  const fs::path dir(o.input);
  const fs::path img_dir = fs::is_directory(dir / "rgb") ? dir / "rgb" : dir;
  const std::vector<std::string> images = list_images(img_dir);
  if (images.empty()) {
    *error = "no images in " + img_dir.string();
    return false;
  }
  fs::path depth_dir = o.gt_depth.empty() ? dir / "depth" : fs::path(o.gt_depth);
  const bool have_depth = fs::is_directory(depth_dir);
  if (!o.gt_depth.empty() && !have_depth) {
    *error = "no ground-truth depth folder " + depth_dir.string();
    return false;
  }
  bool numeric = true;
  for (const std::string& p : images) {
    double v;
    numeric = numeric && parse_number(fs::path(p).stem().string(), &v);
  }
  for (std::size_t i = 0; i < images.size(); ++i) {
    Frame f;
    f.image = images[i];
    const std::string stem = fs::path(images[i]).stem().string();
    if (!numeric || !parse_number(stem, &f.stamp)) f.stamp = static_cast<double>(i) / 30.0;
    if (have_depth) {
      for (const char* ext : {".png", ".PNG"}) {
        const fs::path d = depth_dir / (stem + ext);
        if (f.gt_depth.empty() && fs::exists(d)) f.gt_depth = d.string();
      }
    }
    s->frames.push_back(f);
  }
  std::string gt = o.groundtruth;
  if (gt.empty() && fs::exists(dir / "groundtruth.txt")) gt = (dir / "groundtruth.txt").string();
  if (!gt.empty() && !attach_poses(gt, numeric, s, error)) return false;
  return true;
}

}  // namespace

const char* mode_name(Mode m) {
  switch (m) {
    case Mode::Stream: return "stream";
    case Mode::Pairs: return "pairs";
    case Mode::Single: return "single";
  }
  return "stream";
}

bool parse_mode(const std::string& s, Mode* out) {
  if (s == "stream") *out = Mode::Stream;
  else if (s == "pairs") *out = Mode::Pairs;
  else if (s == "single") *out = Mode::Single;
  else return false;
  return true;
}

double default_max_depth(const std::string& d) {
  if (d == "kitti") return 80.0;
  if (d == "ddad") return 200.0;
  return 10.0;  // tum, bonn, nyu, folder (indoor)
}

const char* default_crop(const std::string& d) {
  if (d == "kitti") return "garg";
  if (d == "nyu") return "nyu";
  return "none";
}

bool load_sequence(const DatasetOptions& o, Sequence* s, std::string* error) {
  *s = Sequence{};
  s->dataset = o.dataset;
  s->max_dt = o.max_dt;
  if (!fs::is_directory(o.input)) {
    *error = "no such folder: " + o.input;
    return false;
  }
  bool ok = false;
  if (o.dataset == "tum" || o.dataset == "bonn") {
    s->depth_scale = 5000.0;
    ok = load_tum(o, s, error);
  } else if (o.dataset == "kitti") {
    s->depth_scale = 256.0;
    s->mode = Mode::Pairs;
    ok = load_kitti(o, s, error);
  } else if (o.dataset == "nyu" || o.dataset == "ddad" || o.dataset == "folder") {
    s->depth_scale = o.dataset == "ddad" ? 256.0 : 1000.0;
    s->mode = o.dataset == "nyu" ? Mode::Single : Mode::Stream;
    ok = load_folder(o, s, error);
  } else if (o.dataset == "visp") {
    ok = load_visp(o, s, error);
  } else {
    *error = "unknown --dataset '" + o.dataset + "' (tum, bonn, kitti, nyu, ddad, folder, visp)";
    return false;
  }
  if (!ok) return false;
  if (o.depth_scale > 0) s->depth_scale = o.depth_scale;
  // Intrinsics: --intrinsics, else the layout's intrinsics.txt, else a known camera.
  const fs::path local = fs::path(o.input) / "intrinsics.txt";
  if (!o.intrinsics.empty()) {
    if (!read_intrinsics_file(o.intrinsics, &s->intrinsics, error)) return false;
    s->intrinsics_source = o.intrinsics;
  } else if (fs::exists(local)) {
    if (!read_intrinsics_file(local.string(), &s->intrinsics, error)) return false;
    s->intrinsics_source = local.string();
  } else if (!s->intrinsics.valid()) {
    known_intrinsics(o.dataset, o.input, &s->intrinsics, &s->intrinsics_source);
  }
  return true;
}

std::vector<std::string> list_images(const std::string& dir) {
  std::vector<std::string> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.is_regular_file() && is_image(e.path())) out.push_back(e.path().string());
  std::sort(out.begin(), out.end());
  return out;
}

bool read_ground_truth_depth(const Sequence& s, const std::string& path, cv::Mat* out, std::string* error) {
  if (s.depth_format == DepthFormat::Png) return read_depth_png(path, s.depth_scale, out, error);
  cv::Mat raw;
  if (!read_visp_depth_bin(path, &raw, error)) return false;
  *out = align_depth_to_color(raw, s.alignment);
  return true;
}

bool read_depth_png(const std::string& path, double scale, cv::Mat* out, std::string* error) {
  const cv::Mat raw = cv::imread(path, cv::IMREAD_ANYDEPTH | cv::IMREAD_GRAYSCALE);
  if (raw.empty()) {
    *error = "cannot read the depth image " + path;
    return false;
  }
  raw.convertTo(*out, CV_32F, 1.0 / scale);
  return true;
}

}  // namespace dvo::tools
