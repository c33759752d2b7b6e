// dvo_eval: runs a .dvo model over a sequence with ground truth and reports the depth metrics
// (median-scaled AbsRel, SqRel, RMSE, RMSE log, delta < 1.25^k), the odometry metrics (ATE after
// Sim(3) alignment, RPE, the paper's ground-plane errors) and the run-time self-check's scores, as
// a markdown table on stdout, optionally JSON (--json), plots (--plots) and the raw predictions
// (--dump, what tests/python/eval_reference.py recomputes everything from). docs/EVALUATION.md.
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>

#include "dataset.h"
#include "dvo/dvo.h"
#include "dvo/kernels/reference.h"
#include "metrics.h"
#include "trajectory.h"

namespace fs = std::filesystem;
using namespace dvo::tools;

namespace {

struct Args {
  std::string model;
  DatasetOptions data;
  std::string crop = "default", mode;
  double min_depth = 1e-3, max_depth = 0;  // 0: the dataset's default
  bool median_scaling = true;
  int threads = 2;
  long max_frames = -1;
  bool self_check = false, pose_refine = false, oracle = false, quiet = false;
  std::string json, plots, plot_prefix, dump;
  int plot_frames = 4;
};

void usage() {
  std::fprintf(
      stderr,
      "usage: dvo_eval --model M.dvo --input DIR [--dataset tum|bonn|kitti|nyu|ddad|folder] [options]\n"
      "  data:    --split FILE (kitti)  --gt-depth DIR  --groundtruth TRAJ (TUM or KITTI format)\n"
      "           --intrinsics FILE ('fx fy cx cy width height')  --depth-scale S (PNG value / S = m)\n"
      "           --max-dt S (timestamp association, default 0.02)  --mode stream|pairs|single\n"
      "  depth:   --min-depth M (default 0.001)  --max-depth M (default 10 indoor, 80 kitti, 200 ddad)\n"
      "           --crop none|garg|eigen|nyu (default garg for kitti, nyu for nyu)  --no-median-scaling\n"
      "  run:     --threads N  --max-frames N  --self-check (needs intrinsics)\n"
      "           --pose-refine (photometric refinement of the pose head's pose; needs intrinsics)\n"
      "           --self-check-oracle (the self-check on ground-truth depth and poses; --model optional)\n"
      "  output:  --json FILE  --plots DIR [--plot-prefix P] [--plot-frames N]  --dump DIR  --quiet\n"
      "docs/EVALUATION.md describes the layouts and every metric.\n");
}

bool parse_args(int argc, char** argv, Args* a) {
  for (int i = 1; i < argc; ++i) {
    const std::string k = argv[i];
    auto next = [&](std::string* dst) {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "dvo_eval: %s needs a value\n", k.c_str());
        return false;
      }
      *dst = argv[++i];
      return true;
    };
    auto number = [&](double* dst) {
      std::string v;
      if (!next(&v)) return false;
      char* end = nullptr;
      *dst = std::strtod(v.c_str(), &end);
      if (!end || *end) {
        std::fprintf(stderr, "dvo_eval: %s: '%s' is not a number\n", k.c_str(), v.c_str());
        return false;
      }
      return true;
    };
    double v = 0;
    if (k == "--model") { if (!next(&a->model)) return false; }
    else if (k == "--dataset") { if (!next(&a->data.dataset)) return false; }
    else if (k == "--input") { if (!next(&a->data.input)) return false; }
    else if (k == "--split") { if (!next(&a->data.split)) return false; }
    else if (k == "--gt-depth") { if (!next(&a->data.gt_depth)) return false; }
    else if (k == "--groundtruth") { if (!next(&a->data.groundtruth)) return false; }
    else if (k == "--intrinsics") { if (!next(&a->data.intrinsics)) return false; }
    else if (k == "--depth-scale") { if (!number(&a->data.depth_scale)) return false; }
    else if (k == "--max-dt") { if (!number(&a->data.max_dt)) return false; }
    else if (k == "--mode") { if (!next(&a->mode)) return false; }
    else if (k == "--min-depth") { if (!number(&a->min_depth)) return false; }
    else if (k == "--max-depth") { if (!number(&a->max_depth)) return false; }
    else if (k == "--crop") { if (!next(&a->crop)) return false; }
    else if (k == "--no-median-scaling") a->median_scaling = false;
    else if (k == "--threads") { if (!number(&v)) return false; a->threads = static_cast<int>(v); }
    else if (k == "--max-frames") { if (!number(&v)) return false; a->max_frames = static_cast<long>(v); }
    else if (k == "--self-check") a->self_check = true;
    else if (k == "--pose-refine") a->pose_refine = true;
    else if (k == "--self-check-oracle") a->oracle = true;
    else if (k == "--json") { if (!next(&a->json)) return false; }
    else if (k == "--plots") { if (!next(&a->plots)) return false; }
    else if (k == "--plot-prefix") { if (!next(&a->plot_prefix)) return false; }
    else if (k == "--plot-frames") { if (!number(&v)) return false; a->plot_frames = static_cast<int>(v); }
    else if (k == "--dump") { if (!next(&a->dump)) return false; }
    else if (k == "--quiet") a->quiet = true;
    else if (k == "-h" || k == "--help") return false;
    else {
      std::fprintf(stderr, "dvo_eval: unknown option %s\n", k.c_str());
      return false;
    }
  }
  if (a->data.input.empty()) {
    std::fprintf(stderr, "dvo_eval: --input is required\n");
    return false;
  }
  if (a->model.empty() && !a->oracle) {
    std::fprintf(stderr, "dvo_eval: --model is required (unless only --self-check-oracle runs)\n");
    return false;
  }
  return true;
}

bool check(dvo_status s, const char* what) {
  if (s == DVO_OK) return true;
  std::fprintf(stderr, "dvo_eval: %s failed: %s (%s)\n", what, dvo_last_error(), dvo_status_name(s));
  return false;
}

std::string fmt(double v) {
  char b[64];
  if (!std::isfinite(v)) return "null";
  std::snprintf(b, sizeof(b), "%.17g", v);
  return b;
}

std::string json_string(const std::string& s) {
  std::string o = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') o += '\\';
    if (static_cast<unsigned char>(c) < 0x20) {
      char b[8];
      std::snprintf(b, sizeof(b), "\\u%04x", c);
      o += b;
      continue;
    }
    o += c;
  }
  return o + "\"";
}

// A float32 [h][w] array in NumPy's .npy format (version 1.0, little endian, C order).
bool write_npy(const std::string& path, const cv::Mat& m) {
  CV_Assert(m.type() == CV_32F && m.isContinuous());
  std::string header = "{'descr': '<f4', 'fortran_order': False, 'shape': (" + std::to_string(m.rows) + ", " +
                       std::to_string(m.cols) + "), }";
  const std::size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header += '\n';
  FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) return false;
  const unsigned char magic[8] = {0x93, 'N', 'U', 'M', 'P', 'Y', 1, 0};
  const uint16_t len = static_cast<uint16_t>(header.size());
  const unsigned char len_le[2] = {static_cast<unsigned char>(len & 0xff), static_cast<unsigned char>(len >> 8)};
  bool ok = std::fwrite(magic, 1, 8, f) == 8 && std::fwrite(len_le, 1, 2, f) == 2 &&
            std::fwrite(header.data(), 1, header.size(), f) == header.size() &&
            std::fwrite(m.ptr<float>(), sizeof(float), m.total(), f) == m.total();
  return std::fclose(f) == 0 && ok;
}

// The prediction (model resolution) at the ground truth's resolution: inverse depth resized
// bilinearly (cv::INTER_LINEAR, half-pixel centres) and inverted, as Monodepth2 resizes disparity.
cv::Mat resize_depth(const cv::Mat& depth, int w, int h) {
  if (depth.cols == w && depth.rows == h) return depth.clone();
  cv::Mat inv = 1.0f / depth, out;
  cv::resize(inv, out, cv::Size(w, h), 0, 0, cv::INTER_LINEAR);
  return 1.0f / out;
}

// ---- plots ----------------------------------------------------------------------------------

cv::Mat with_title(const cv::Mat& img, const std::string& title, int width) {
  cv::Mat scaled;
  const int height = std::max(1, static_cast<int>(std::lround(double(img.rows) * width / img.cols)));
  cv::resize(img, scaled, cv::Size(width, height), 0, 0, cv::INTER_NEAREST);
  cv::Mat out(height + 24, width, CV_8UC3, cv::Scalar(255, 255, 255));
  scaled.copyTo(out(cv::Rect(0, 24, width, height)));
  cv::putText(out, title, cv::Point(4, 17), cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  return out;
}

// Inverse depth between lo and hi (1/m) through MAGMA; invalid (<= 0) pixels black.
cv::Mat colour_depth(const cv::Mat& depth, double inv_lo, double inv_hi) {
  cv::Mat grey(depth.size(), CV_8U), out;
  for (int y = 0; y < depth.rows; ++y)
    for (int x = 0; x < depth.cols; ++x) {
      const float d = depth.at<float>(y, x);
      const double v = d > 0 ? (1.0 / d - inv_lo) / std::max(1e-9, inv_hi - inv_lo) : 0;
      grey.at<uint8_t>(y, x) = static_cast<uint8_t>(std::lround(255.0 * std::min(1.0, std::max(0.0, v))));
    }
  cv::applyColorMap(grey, out, cv::COLORMAP_MAGMA);
  for (int y = 0; y < depth.rows; ++y)
    for (int x = 0; x < depth.cols; ++x)
      if (!(depth.at<float>(y, x) > 0)) out.at<cv::Vec3b>(y, x) = cv::Vec3b(0, 0, 0);
  return out;
}

cv::Mat colour_unit(const cv::Mat& v, double hi, const cv::Mat& valid, int map) {
  cv::Mat grey, out;
  v.convertTo(grey, CV_8U, 255.0 / hi);
  cv::applyColorMap(grey, out, map);
  if (!valid.empty()) out.setTo(cv::Scalar(0, 0, 0), ~valid);
  return out;
}

struct PlotFrame {
  long index = 0;
  cv::Mat image, gt, pred_scaled, confidence;
  double abs_rel = 0;
};

bool plot_depth(const PlotFrame& f, const DepthParams& p, const std::string& path) {
  const Box b = crop_box(p.crop, f.gt.cols, f.gt.rows);
  cv::Mat valid(f.gt.size(), CV_8U, cv::Scalar(0));
  std::vector<float> inv;
  for (int y = std::max(0, b.y0); y < std::min(f.gt.rows, b.y1); ++y)
    for (int x = std::max(0, b.x0); x < std::min(f.gt.cols, b.x1); ++x) {
      const float g = f.gt.at<float>(y, x);
      if (g > p.min_depth && g < p.max_depth) {
        valid.at<uint8_t>(y, x) = 255;
        inv.push_back(1.0f / g);
      }
    }
  if (inv.empty()) return false;
  std::sort(inv.begin(), inv.end());
  const double lo = inv[inv.size() / 50], hi = inv[inv.size() * 49 / 50];
  cv::Mat gt_shown = f.gt.clone();
  gt_shown.setTo(0, ~valid);
  cv::Mat err = cv::abs(f.gt - f.pred_scaled) / cv::max(f.gt, 1e-6f);
  err.setTo(0, ~valid);
  err = cv::min(err, 0.5);
  const int w = std::min(320, std::max(240, f.gt.cols));
  std::vector<cv::Mat> panels = {
      with_title(f.image, "input", w),
      with_title(colour_depth(gt_shown, lo, hi), "ground truth", w),
      with_title(colour_depth(f.pred_scaled, lo, hi), "prediction (scaled)", w),
      with_title(colour_unit(err, 0.5, valid, cv::COLORMAP_INFERNO), "AbsRel error 0 - 0.5", w)};
  if (!f.confidence.empty())
    panels.push_back(with_title(colour_unit(f.confidence, 1.0, cv::Mat(), cv::COLORMAP_VIRIDIS),
                                "self-check confidence 0 - 1", w));
  cv::Mat row;
  cv::hconcat(panels, row);
  char caption[160];
  std::snprintf(caption, sizeof(caption), "frame %ld   AbsRel %.3f   (crop %s, %.3g to %.3g m)", f.index, f.abs_rel,
                crop_name(p.crop), p.min_depth, p.max_depth);
  cv::Mat out(row.rows + 22, row.cols, CV_8UC3, cv::Scalar(255, 255, 255));
  row.copyTo(out(cv::Rect(0, 22, row.cols, row.rows)));
  cv::putText(out, caption, cv::Point(4, 16), cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  return cv::imwrite(path, out);
}

double nice_step(double range) {
  const double raw = range / 6.0;
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0, 10.0})
    if (m * p >= raw) return m * p;
  return 10 * p;
}

bool plot_trajectory(const OdometryMetrics& m, const std::string& title, const std::string& path) {
  const int size = 640, margin = 60;
  double x0 = 1e30, x1 = -1e30, z0 = 1e30, z1 = -1e30;
  for (const auto* set : {&m.est_ground, &m.gt_anchored})
    for (const Mat4& p : *set) {
      x0 = std::min(x0, p[3]);
      x1 = std::max(x1, p[3]);
      z0 = std::min(z0, p[11]);
      z1 = std::max(z1, p[11]);
    }
  const double span = std::max({x1 - x0, z1 - z0, 1e-3}) * 1.1;
  const double cx = 0.5 * (x0 + x1), cz = 0.5 * (z0 + z1);
  const double scale = (size - 2 * margin) / span;
  auto px = [&](double x, double z) {
    return cv::Point(static_cast<int>(std::lround(size / 2 + (x - cx) * scale)),
                     static_cast<int>(std::lround(size / 2 - (z - cz) * scale)));
  };
  cv::Mat img(size, size, CV_8UC3, cv::Scalar(255, 255, 255));
  const double step = nice_step(span);
  char label[32];
  for (double g = std::ceil((cx - span / 2) / step) * step; g <= cx + span / 2; g += step) {
    const cv::Point a = px(g, cz - span / 2), b = px(g, cz + span / 2);
    cv::line(img, a, b, cv::Scalar(225, 225, 225), 1);
    std::snprintf(label, sizeof(label), "%.3g", std::fabs(g) < 1e-12 ? 0.0 : g);
    cv::putText(img, label, cv::Point(a.x - 12, size - margin / 2 + 4), cv::FONT_HERSHEY_SIMPLEX, 0.4,
                cv::Scalar(90, 90, 90), 1, cv::LINE_AA);
  }
  for (double g = std::ceil((cz - span / 2) / step) * step; g <= cz + span / 2; g += step) {
    const cv::Point a = px(cx - span / 2, g), b = px(cx + span / 2, g);
    cv::line(img, a, b, cv::Scalar(225, 225, 225), 1);
    std::snprintf(label, sizeof(label), "%.3g", std::fabs(g) < 1e-12 ? 0.0 : g);
    cv::putText(img, label, cv::Point(4, a.y + 4), cv::FONT_HERSHEY_SIMPLEX, 0.4, cv::Scalar(90, 90, 90), 1,
                cv::LINE_AA);
  }
  auto draw = [&](const std::vector<Mat4>& poses, cv::Scalar colour) {
    for (std::size_t i = 1; i < poses.size(); ++i)
      cv::line(img, px(poses[i - 1][3], poses[i - 1][11]), px(poses[i][3], poses[i][11]), colour, 2, cv::LINE_AA);
    for (std::size_t i = 0; i < poses.size(); ++i) {
      // heading arrows every few poses: the camera's forward axis projected on x-z
      if (i % std::max<std::size_t>(1, poses.size() / 12) != 0) continue;
      const double fx = poses[i][2], fz = poses[i][10], n = std::max(1e-9, std::hypot(fx, fz));
      const cv::Point a = px(poses[i][3], poses[i][11]);
      const cv::Point b(a.x + static_cast<int>(std::lround(14 * fx / n)), a.y - static_cast<int>(std::lround(14 * fz / n)));
      cv::arrowedLine(img, a, b, colour, 1, cv::LINE_AA, 0, 0.3);
    }
    if (!poses.empty()) cv::circle(img, px(poses[0][3], poses[0][11]), 5, colour, 2, cv::LINE_AA);
  };
  draw(m.gt_anchored, cv::Scalar(60, 160, 60));
  draw(m.est_ground, cv::Scalar(40, 40, 220));
  cv::putText(img, title, cv::Point(10, 22), cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  char info[200];
  std::snprintf(info, sizeof(info), "ATE %.4f m (Sim(3))  ground plane %.4f m / %.3f deg (scale %.3g)", m.ate_rmse,
                m.ground_trans_mean, m.ground_rot_mean_deg, m.ground_scale);
  cv::putText(img, info, cv::Point(10, 42), cv::FONT_HERSHEY_SIMPLEX, 0.42, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  cv::line(img, cv::Point(size - 200, 62), cv::Point(size - 170, 62), cv::Scalar(60, 160, 60), 2);
  cv::putText(img, "ground truth", cv::Point(size - 162, 66), cv::FONT_HERSHEY_SIMPLEX, 0.42, cv::Scalar(0, 0, 0), 1,
              cv::LINE_AA);
  cv::line(img, cv::Point(size - 200, 80), cv::Point(size - 170, 80), cv::Scalar(40, 40, 220), 2);
  cv::putText(img, "estimate (scaled)", cv::Point(size - 162, 84), cv::FONT_HERSHEY_SIMPLEX, 0.42,
              cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  cv::putText(img, "x (m), right", cv::Point(size / 2 - 40, size - 8), cv::FONT_HERSHEY_SIMPLEX, 0.42,
              cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  cv::putText(img, "z (m), forward", cv::Point(4, margin - 6), cv::FONT_HERSHEY_SIMPLEX, 0.42, cv::Scalar(0, 0, 0), 1,
              cv::LINE_AA);
  return cv::imwrite(path, img);
}

bool plot_quality(const std::vector<std::pair<long, double>>& q, const std::vector<std::pair<long, double>>& oracle,
                  const std::string& path) {
  const int w = 640, h = 240, ml = 40, mr = 10, mt = 30, mb = 30;
  cv::Mat img(h, w, CV_8UC3, cv::Scalar(255, 255, 255));
  long last = 1;
  for (const auto& v : q) last = std::max(last, v.first);
  for (const auto& v : oracle) last = std::max(last, v.first);
  auto px = [&](long i, double v) {
    return cv::Point(ml + static_cast<int>(std::lround(double(i) / last * (w - ml - mr))),
                     mt + static_cast<int>(std::lround((1.0 - v) * (h - mt - mb))));
  };
  for (double g = 0; g <= 1.0001; g += 0.25) {
    cv::line(img, px(0, g), px(last, g), cv::Scalar(225, 225, 225), 1);
    char l[16];
    std::snprintf(l, sizeof(l), "%.2f", g);
    cv::putText(img, l, cv::Point(2, px(0, g).y + 4), cv::FONT_HERSHEY_SIMPLEX, 0.35, cv::Scalar(90, 90, 90), 1);
  }
  auto draw = [&](const std::vector<std::pair<long, double>>& s, cv::Scalar c) {
    for (std::size_t i = 1; i < s.size(); ++i)
      cv::line(img, px(s[i - 1].first, s[i - 1].second), px(s[i].first, s[i].second), c, 2, cv::LINE_AA);
    for (const auto& v : s) cv::circle(img, px(v.first, v.second), 3, c, -1, cv::LINE_AA);
  };
  draw(oracle, cv::Scalar(60, 160, 60));
  draw(q, cv::Scalar(40, 40, 220));
  cv::putText(img, "self-check quality per frame: model (red), ground-truth depth and pose (green)", cv::Point(ml, 18),
              cv::FONT_HERSHEY_SIMPLEX, 0.42, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  const long tick = std::max(1L, static_cast<long>(nice_step(double(last))));
  for (long i = 0; i <= last; i += tick) {
    char l[16];
    std::snprintf(l, sizeof(l), "%ld", i);
    cv::putText(img, l, cv::Point(px(i, 0).x - 4, h - mb + 14), cv::FONT_HERSHEY_SIMPLEX, 0.35,
                cv::Scalar(90, 90, 90), 1, cv::LINE_AA);
  }
  cv::putText(img, "frame", cv::Point(w / 2 - 16, h - 4), cv::FONT_HERSHEY_SIMPLEX, 0.4, cv::Scalar(0, 0, 0), 1,
              cv::LINE_AA);
  return cv::imwrite(path, img);
}

// ---- the self-check on ground truth -----------------------------------------------------------

struct OracleFrame {
  long index;
  dvo::kernels::ref::SelfCheckScore score;
};

bool run_oracle(const Sequence& seq, long frames, std::vector<OracleFrame>* out, std::string* error) {
  namespace k = dvo::kernels::ref;
  if (!seq.intrinsics.valid()) {
    *error = "--self-check-oracle needs the intrinsics (--intrinsics FILE or the layout's intrinsics.txt)";
    return false;
  }
  cv::Mat prev_grey, prev_depth;
  long prev_index = -2;
  for (long i = 0; i < frames; ++i) {
    const Frame& f = seq.frames[i];
    if (f.gt_depth.empty() || f.gt_pose < 0) continue;
    cv::Mat depth;
    if (!read_depth_png(f.gt_depth, seq.depth_scale, &depth, error)) return false;
    const cv::Mat bgr = cv::imread(f.image, cv::IMREAD_COLOR);
    if (bgr.empty()) {
      *error = "cannot read " + f.image;
      return false;
    }
    cv::Mat grey(depth.size(), CV_32F);
    k::image_to_grey(bgr.data, bgr.cols, bgr.rows, static_cast<std::ptrdiff_t>(bgr.step[0]), true, grey.ptr<float>(),
                     depth.cols, depth.rows, 0, depth.rows);
    if (prev_index == i - 1) {
      const Intrinsics K = scale_intrinsics(
          seq.intrinsics.width > 0 ? seq.intrinsics : Intrinsics{seq.intrinsics.fx, seq.intrinsics.fy, seq.intrinsics.cx,
                                                                 seq.intrinsics.cy, bgr.cols, bgr.rows},
          depth.cols, depth.rows);
      const Mat4 T = multiply4(inverse_rigid(seq.gt_poses[seq.frames[i - 1].gt_pose]), seq.gt_poses[f.gt_pose]);
      std::vector<double> stats(std::size_t(depth.rows) * k::kSelfCheckRowStats);
      k::SelfCheckArgs a;
      a.depth = depth.ptr<float>();
      a.prev_depth = prev_depth.ptr<float>();
      a.grey = grey.ptr<float>();
      a.prev_grey = prev_grey.ptr<float>();
      a.width = depth.cols;
      a.height = depth.rows;
      a.fx = static_cast<float>(K.fx);
      a.fy = static_cast<float>(K.fy);
      a.cx = static_cast<float>(K.cx);
      a.cy = static_cast<float>(K.cy);
      for (int r = 0; r < 12; ++r) a.pose[r] = static_cast<float>(T[r]);
      a.row_stats = stats.data();
      k::self_check_rows(a, 0, depth.rows);
      out->push_back({i, k::self_check_reduce(stats.data(), depth.cols, depth.rows)});
    }
    prev_grey = grey;
    prev_depth = depth;
    prev_index = i;
  }
  return true;
}

struct FrameRecord {
  long index = 0;
  double stamp = 0;
  bool has_depth = false;
  DepthMetrics depth;
  double scale = 0;
  long valid = 0;
  float quality = -1;
  double ms = 0;
};

}  // namespace

int main(int argc, char** argv) {
  Args args;
  if (!parse_args(argc, argv, &args)) {
    usage();
    return 2;
  }
  Sequence seq;
  std::string error;
  if (!load_sequence(args.data, &seq, &error)) {
    std::fprintf(stderr, "dvo_eval: %s\n", error.c_str());
    return 1;
  }
  if (!args.mode.empty() && !parse_mode(args.mode, &seq.mode)) {
    std::fprintf(stderr, "dvo_eval: --mode must be stream, pairs or single\n");
    return 2;
  }
  DepthParams dp;
  dp.min_depth = args.min_depth;
  dp.max_depth = args.max_depth > 0 ? args.max_depth : default_max_depth(seq.dataset);
  dp.median_scaling = args.median_scaling;
  if (!parse_crop(args.crop == "default" ? default_crop(seq.dataset) : args.crop, &dp.crop)) {
    std::fprintf(stderr, "dvo_eval: --crop must be none, garg, eigen or nyu\n");
    return 2;
  }
  if (!(dp.min_depth > 0) || !(dp.max_depth > dp.min_depth)) {
    std::fprintf(stderr, "dvo_eval: need 0 < --min-depth < --max-depth\n");
    return 2;
  }
  const long n_frames = args.max_frames >= 0 ? std::min<long>(args.max_frames, seq.frames.size())
                                             : static_cast<long>(seq.frames.size());
  for (const std::string* dir : {&args.plots, &args.dump})
    if (!dir->empty()) {
      std::error_code ec;
      fs::create_directories(*dir, ec);
      if (ec) {
        std::fprintf(stderr, "dvo_eval: cannot create %s: %s\n", dir->c_str(), ec.message().c_str());
        return 1;
      }
    }

  // Which frames get a depth plot: evenly spread over those with ground-truth depth.
  std::vector<long> with_depth;
  for (long i = 0; i < n_frames; ++i)
    if (!seq.frames[i].gt_depth.empty()) with_depth.push_back(i);
  std::vector<long> plot_at;
  if (!args.plots.empty() && args.plot_frames > 0 && !with_depth.empty()) {
    const int np = std::min<int>(args.plot_frames, with_depth.size());
    for (int k = 0; k < np; ++k) {
      // frames 1.. rather than 0 in stream mode (frame 0 is decoded against itself)
      const std::size_t j = np == 1 ? with_depth.size() / 2 : (with_depth.size() - 1) * (k + 1) / (np + 1) + 1;
      plot_at.push_back(with_depth[std::min(j, with_depth.size() - 1)]);
    }
  }

  std::vector<FrameRecord> records;
  std::vector<PlotFrame> plot_frames;
  std::vector<std::array<float, 16>> relative;
  Trajectory trajectory;
  dvo_model_info info{};
  dvo_arena_info arena{};
  bool self_check_on = false;
  Intrinsics model_k;
  double total_ms = 0;
  int session_w = 0, session_h = 0;

  if (!args.model.empty()) {
    dvo_model* model = nullptr;
    if (!check(dvo_model_open_file(args.model.c_str(), &model), "opening the model")) return 1;
    dvo_model_get_info(model, &info);
    const cv::Mat first = cv::imread(seq.frames[0].image, cv::IMREAD_COLOR);
    if (first.empty()) {
      std::fprintf(stderr, "dvo_eval: cannot read %s\n", seq.frames[0].image.c_str());
      return 1;
    }
    session_w = first.cols;
    session_h = first.rows;
    dvo_session_options o = dvo_session_default_options();
    o.num_threads = args.threads;
    o.input_width = session_w;
    o.input_height = session_h;
    o.pixel_format = DVO_PIXEL_BGR8;
    if (args.self_check || args.pose_refine) {
      if (!seq.intrinsics.valid()) {
        std::fprintf(stderr,
                     "dvo_eval: %s needs the camera intrinsics (--intrinsics FILE 'fx fy cx cy width "
                     "height', or intrinsics.txt in the sequence folder)\n",
                     args.self_check ? "--self-check" : "--pose-refine");
        return 1;
      }
      Intrinsics k = seq.intrinsics;
      if (k.width <= 0) {
        k.width = session_w;
        k.height = session_h;
      }
      model_k = scale_intrinsics(k, info.width, info.height);
      o.self_check = args.self_check ? 1 : 0;
      o.pose_refine = args.pose_refine ? 1 : 0;
      o.fx = static_cast<float>(model_k.fx);
      o.fy = static_cast<float>(model_k.fy);
      o.cx = static_cast<float>(model_k.cx);
      o.cy = static_cast<float>(model_k.cy);
      self_check_on = args.self_check;
    }
    if (!check(dvo_session_arena_size(model, &o, &arena), "sizing the arena")) return 1;
    dvo_session* session = nullptr;
    if (!check(dvo_session_create(model, &o, &session), "creating the session")) return 1;
    if (!args.quiet)
      std::fprintf(stderr, "dvo_eval: %s (%s) %dx%d on %s (%s, %ld frames, %s mode)%s%s\n", info.name, info.variant,
                   info.width, info.height, args.data.input.c_str(), seq.dataset.c_str(), n_frames,
                   mode_name(seq.mode), self_check_on ? ", self-check on" : "", args.pose_refine ? ", pose refinement on" : "");

    auto load = [&](const std::string& path, cv::Mat* img) {
      *img = cv::imread(path, cv::IMREAD_COLOR);
      if (img->empty()) {
        std::fprintf(stderr, "dvo_eval: cannot read %s\n", path.c_str());
        return false;
      }
      if (img->cols != session_w || img->rows != session_h) {
        cv::Mat r;
        cv::resize(*img, r, cv::Size(session_w, session_h), 0, 0, cv::INTER_LINEAR);
        *img = r;
      }
      if (!img->isContinuous()) *img = img->clone();
      return true;
    };
    auto push = [&](const cv::Mat& img, dvo_frame_result* r) {
      const dvo_image image{img.data, img.cols, img.rows, static_cast<int>(img.step[0])};
      return check(dvo_session_push_frame(session, &image, r), "push_frame");
    };

    std::size_t next_plot = 0;
    const bool progress = !args.quiet && isatty(fileno(stderr));
    for (long i = 0; i < n_frames; ++i) {
      const Frame& f = seq.frames[i];
      cv::Mat img;
      if (!load(f.image, &img)) return 1;
      dvo_frame_result r;
      const auto t0 = std::chrono::steady_clock::now();
      if (seq.mode != Mode::Stream) {
        dvo_session_reset(session);
        if (seq.mode == Mode::Pairs && !f.prev_image.empty()) {
          cv::Mat prev;
          if (!load(f.prev_image, &prev) || !push(prev, &r)) return 1;
        }
      }
      if (!push(img, &r)) return 1;
      FrameRecord rec;
      rec.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      total_ms += rec.ms;
      rec.index = i;
      rec.stamp = f.stamp;
      rec.quality = r.quality;
      std::array<float, 16> rel;
      std::copy(r.pose, r.pose + 16, rel.begin());
      relative.push_back(rel);
      trajectory.push(f.stamp, r.pose);

      if (!f.gt_depth.empty()) {
        cv::Mat gt;
        if (!read_depth_png(f.gt_depth, seq.depth_scale, &gt, &error)) {
          std::fprintf(stderr, "dvo_eval: %s\n", error.c_str());
          return 1;
        }
        const cv::Mat pred_model(r.depth_height, r.depth_width, CV_32F, const_cast<float*>(r.depth),
                                 std::size_t(r.depth_stride) * sizeof(float));
        cv::Mat pred = resize_depth(pred_model, gt.cols, gt.rows);
        rec.has_depth =
            depth_metrics(pred.ptr<float>(), gt.ptr<float>(), gt.cols, gt.rows, dp, &rec.depth, &rec.scale, &rec.valid);
        if (!args.dump.empty()) {
          char name[64];
          std::snprintf(name, sizeof(name), "pred_%06ld.npy", i);
          bool ok = write_npy((fs::path(args.dump) / name).string(), pred);
          std::snprintf(name, sizeof(name), "gt_%06ld.npy", i);
          ok = ok && write_npy((fs::path(args.dump) / name).string(), gt);
          if (!ok) {
            std::fprintf(stderr, "dvo_eval: cannot write into %s\n", args.dump.c_str());
            return 1;
          }
        }
        if (next_plot < plot_at.size() && plot_at[next_plot] == i) {
          while (next_plot < plot_at.size() && plot_at[next_plot] == i) ++next_plot;
          if (rec.has_depth) {
            PlotFrame pf;
            pf.index = i;
            cv::resize(img, pf.image, gt.size(), 0, 0, cv::INTER_AREA);
            pf.gt = gt;
            pf.pred_scaled = pred * rec.scale;
            pf.pred_scaled = cv::min(cv::max(pf.pred_scaled, dp.min_depth), dp.max_depth);
            pf.abs_rel = rec.depth.abs_rel;
            if (r.confidence)
              cv::Mat(r.depth_height, r.depth_width, CV_32F, const_cast<float*>(r.confidence),
                      std::size_t(r.depth_stride) * sizeof(float))
                  .copyTo(pf.confidence);
            plot_frames.push_back(pf);
          }
        }
      }
      records.push_back(rec);
      if (progress) std::fprintf(stderr, "\rdvo_eval: frame %ld/%ld  %.1f ms   ", i + 1, n_frames, rec.ms);
    }
    if (progress) std::fprintf(stderr, "\n");
    dvo_session_destroy(session);
    dvo_model_close(model);
  }

  // ---- aggregate ------------------------------------------------------------------------------
  std::vector<DepthMetrics> per_image;
  double scale_sum = 0;
  for (const FrameRecord& r : records)
    if (r.has_depth) {
      per_image.push_back(r.depth);
      scale_sum += r.scale;
    }
  const DepthMetrics depth = mean_depth_metrics(per_image);

  OdometryMetrics odo;
  bool have_odo = false;
  if (!records.empty() && seq.mode == Mode::Stream) {
    std::vector<Mat4> est, gt;
    for (std::size_t i = 0; i < records.size(); ++i)
      if (seq.frames[i].gt_pose >= 0) {
        est.push_back(trajectory.poses()[i]);
        gt.push_back(seq.gt_poses[seq.frames[i].gt_pose]);
      }
    have_odo = odometry_metrics(est, gt, &odo);
  }

  std::vector<std::pair<long, double>> quality;
  double q_sum = 0, q_min = 1e30;
  for (const FrameRecord& r : records)
    if (r.quality >= 0) {
      quality.push_back({r.index, r.quality});
      q_sum += r.quality;
      q_min = std::min<double>(q_min, r.quality);
    }
  std::vector<OracleFrame> oracle;
  if (args.oracle && !run_oracle(seq, n_frames, &oracle, &error)) {
    std::fprintf(stderr, "dvo_eval: %s\n", error.c_str());
    return 1;
  }
  double o_sum = 0;
  for (const OracleFrame& o : oracle) o_sum += o.score.quality;

  // ---- markdown ---------------------------------------------------------------------------------
  std::printf("## dvo_eval: %s on %s\n\n", args.model.empty() ? "(no model)" : fs::path(args.model).filename().c_str(),
              args.data.input.c_str());
  std::printf("dataset %s, %ld frames, %s mode", seq.dataset.c_str(), n_frames, mode_name(seq.mode));
  if (!args.model.empty())
    std::printf(", model %s (%s) at %dx%d, %d threads, %.1f ms/frame", info.name, info.variant, info.width, info.height,
                args.threads, records.empty() ? 0.0 : total_ms / records.size());
  std::printf("\n\n");
  if (!per_image.empty()) {
    std::printf("| depth: %zu images, %s, %g < gt < %g m, crop %s | AbsRel | SqRel | RMSE | RMSE log | d<1.25 | "
                "d<1.25^2 | d<1.25^3 |\n|---|---|---|---|---|---|---|---|\n",
                per_image.size(), dp.median_scaling ? "median-scaled" : "unscaled", dp.min_depth, dp.max_depth,
                crop_name(dp.crop));
    std::printf("| %s | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f |\n\n",
                args.model.empty() ? "" : fs::path(args.model).stem().c_str(), depth.abs_rel, depth.sq_rel, depth.rmse,
                depth.rmse_log, depth.a1, depth.a2, depth.a3);
  }
  if (have_odo) {
    std::printf("| odometry: %d poses, Sim(3)-aligned | ATE RMSE (m) | RPE trans RMSE (m) | RPE rot RMSE (deg) | "
                "ground-plane trans (m) | ground-plane rot (deg) | scale |\n|---|---|---|---|---|---|---|\n",
                odo.poses);
    std::printf("| %s | %.4f | %.4f | %.4f | %.4f | %.4f | %.4g |\n\n",
                args.model.empty() ? "" : fs::path(args.model).stem().c_str(), odo.ate_rmse, odo.rpe_trans_rmse,
                odo.rpe_rot_rmse_deg, odo.ground_trans_mean, odo.ground_rot_mean_deg, odo.scale);
  }
  if (!quality.empty() || !oracle.empty()) {
    std::printf("| self-check | frames | mean quality | min quality |\n|---|---|---|---|\n");
    if (!quality.empty())
      std::printf("| model depth and pose | %zu | %.4f | %.4f |\n", quality.size(), q_sum / quality.size(), q_min);
    if (!oracle.empty()) {
      double m = 1e30;
      for (const OracleFrame& o : oracle) m = std::min<double>(m, o.score.quality);
      std::printf("| ground-truth depth and pose | %zu | %.4f | %.4f |\n", oracle.size(), o_sum / oracle.size(), m);
    }
    std::printf("\n");
  }
  if (self_check_on && quality.empty()) std::printf("self-check: no frame had a previous frame (%s mode)\n\n",
                                                    mode_name(seq.mode));

  // ---- JSON -------------------------------------------------------------------------------------
  if (!args.json.empty()) {
    std::ostringstream j;
    j << "{\n  \"model\": " << json_string(args.model) << ",\n  \"input\": " << json_string(args.data.input)
      << ",\n  \"dataset\": " << json_string(seq.dataset) << ",\n  \"mode\": " << json_string(mode_name(seq.mode))
      << ",\n  \"frames\": " << n_frames << ",\n";
    if (!args.model.empty())
      j << "  \"model_info\": {\"name\": " << json_string(info.name) << ", \"variant\": " << json_string(info.variant)
        << ", \"width\": " << info.width << ", \"height\": " << info.height << ", \"threads\": " << args.threads
        << ", \"pose_refine\": " << (args.pose_refine ? "true" : "false") << ", \"arena_bytes\": " << arena.arena_bytes << ", \"mean_ms\": "
        << fmt(records.empty() ? 0.0 : total_ms / records.size()) << "},\n";
    j << "  \"depth\": {\"images\": " << per_image.size() << ", \"min_depth\": " << fmt(dp.min_depth)
      << ", \"max_depth\": " << fmt(dp.max_depth) << ", \"crop\": " << json_string(crop_name(dp.crop))
      << ", \"median_scaling\": " << (dp.median_scaling ? "true" : "false");
    if (!per_image.empty()) {
      for (int k = 0; k < kNumDepthMetrics; ++k) j << ", \"" << kDepthMetricNames[k] << "\": " << fmt(depth_metric(depth, k));
      j << ", \"median_scale_mean\": " << fmt(scale_sum / per_image.size());
    }
    j << "},\n  \"odometry\": ";
    if (have_odo) {
      j << "{\"poses\": " << odo.poses << ", \"pairs\": " << odo.pairs << ", \"scale\": " << fmt(odo.scale)
        << ", \"ate_rmse\": " << fmt(odo.ate_rmse) << ", \"ate_mean\": " << fmt(odo.ate_mean)
        << ", \"ate_median\": " << fmt(odo.ate_median) << ", \"rpe_trans_rmse\": " << fmt(odo.rpe_trans_rmse)
        << ", \"rpe_trans_mean\": " << fmt(odo.rpe_trans_mean) << ", \"rpe_rot_rmse_deg\": " << fmt(odo.rpe_rot_rmse_deg)
        << ", \"rpe_rot_mean_deg\": " << fmt(odo.rpe_rot_mean_deg)
        << ", \"ground_scale\": " << fmt(odo.ground_scale) << ", \"ground_trans_mean\": " << fmt(odo.ground_trans_mean)
        << ", \"ground_rot_mean_deg\": " << fmt(odo.ground_rot_mean_deg) << "}";
    } else {
      j << "null";
    }
    j << ",\n  \"self_check\": ";
    if (self_check_on) {
      j << "{\"fx\": " << fmt(model_k.fx) << ", \"fy\": " << fmt(model_k.fy) << ", \"cx\": " << fmt(model_k.cx)
        << ", \"cy\": " << fmt(model_k.cy) << ", \"frames\": " << quality.size()
        << ", \"mean_quality\": " << fmt(quality.empty() ? NAN : q_sum / quality.size()) << "}";
    } else {
      j << "null";
    }
    j << ",\n  \"self_check_oracle\": ";
    if (args.oracle) {
      j << "{\"frames\": " << oracle.size() << ", \"mean_quality\": " << fmt(oracle.empty() ? NAN : o_sum / oracle.size())
        << ", \"per_frame\": [";
      for (std::size_t i = 0; i < oracle.size(); ++i)
        j << (i ? ", " : "") << "{\"index\": " << oracle[i].index << ", \"quality\": " << fmt(oracle[i].score.quality)
          << ", \"valid_fraction\": " << fmt(oracle[i].score.valid_fraction)
          << ", \"photometric\": " << fmt(oracle[i].score.photometric) << ", \"ddiff\": " << fmt(oracle[i].score.ddiff)
          << ", \"consistent_fraction\": " << fmt(oracle[i].score.consistent_fraction) << "}";
      j << "]}";
    } else {
      j << "null";
    }
    j << ",\n  \"per_frame\": [\n";
    for (std::size_t i = 0; i < records.size(); ++i) {
      const FrameRecord& r = records[i];
      j << "    {\"index\": " << r.index << ", \"stamp\": " << fmt(r.stamp) << ", \"ms\": " << fmt(r.ms)
        << ", \"quality\": " << fmt(r.quality);
      if (r.has_depth) {
        j << ", \"scale\": " << fmt(r.scale) << ", \"valid_pixels\": " << r.valid;
        for (int k = 0; k < kNumDepthMetrics; ++k) j << ", \"" << kDepthMetricNames[k] << "\": " << fmt(depth_metric(r.depth, k));
      }
      j << "}" << (i + 1 < records.size() ? ",\n" : "\n");
    }
    j << "  ]\n}\n";
    std::ofstream out(args.json);
    out << j.str();
    if (!out) {
      std::fprintf(stderr, "dvo_eval: cannot write %s\n", args.json.c_str());
      return 1;
    }
  }

  // ---- dump (tests/python/eval_reference.py) ----------------------------------------------------
  if (!args.dump.empty()) {
    const fs::path d(args.dump);
    FILE* f = std::fopen((d / "relative_poses.txt").c_str(), "w");
    if (!f) {
      std::fprintf(stderr, "dvo_eval: cannot write into %s\n", args.dump.c_str());
      return 1;
    }
    std::fprintf(f, "# index timestamp T_prev_cur (16 floats, row-major, as dvo_frame_result.pose)\n");
    for (std::size_t i = 0; i < relative.size(); ++i) {
      std::fprintf(f, "%zu %.17g", i, records[i].stamp);
      for (float v : relative[i]) std::fprintf(f, " %.9g", v);
      std::fprintf(f, "\n");
    }
    std::fclose(f);
    std::ostringstream m;
    m << "{\n  \"dataset\": " << json_string(seq.dataset) << ",\n  \"mode\": " << json_string(mode_name(seq.mode))
      << ",\n  \"min_depth\": " << fmt(dp.min_depth) << ",\n  \"max_depth\": " << fmt(dp.max_depth)
      << ",\n  \"crop\": " << json_string(crop_name(dp.crop))
      << ",\n  \"median_scaling\": " << (dp.median_scaling ? "true" : "false")
      << ",\n  \"groundtruth\": " << json_string(seq.gt_pose_file.empty() ? "" : fs::absolute(seq.gt_pose_file).string())
      << ",\n  \"groundtruth_format\": " << json_string(seq.gt_pose_format)
      << ",\n  \"association\": " << json_string(seq.association) << ",\n  \"max_dt\": " << fmt(seq.max_dt)
      << ",\n  \"depth_frames\": [";
    bool first = true;
    for (const FrameRecord& r : records)
      if (!seq.frames[r.index].gt_depth.empty()) {
        char name[64];
        std::snprintf(name, sizeof(name), "%06ld", r.index);
        m << (first ? "" : ", ") << "{\"index\": " << r.index << ", \"pred\": \"pred_" << name << ".npy\", \"gt\": \"gt_"
          << name << ".npy\"}";
        first = false;
      }
    m << "]\n}\n";
    std::ofstream out(d / "meta.json");
    out << m.str();
  }

  // ---- plots ------------------------------------------------------------------------------------
  if (!args.plots.empty()) {
    const fs::path d(args.plots);
    bool ok = true;
    std::vector<std::string> written;
    if (have_odo) {
      const std::string p = (d / (args.plot_prefix + "trajectory.png")).string();
      ok = plot_trajectory(odo, "top view: x-z plane of the first camera (y down)", p) && ok;
      written.push_back(p);
    }
    for (const PlotFrame& pf : plot_frames) {
      char name[64];
      std::snprintf(name, sizeof(name), "depth_%06ld.png", pf.index);
      const std::string p = (d / (args.plot_prefix + name)).string();
      ok = plot_depth(pf, dp, p) && ok;
      written.push_back(p);
    }
    if (!quality.empty() || !oracle.empty()) {
      std::vector<std::pair<long, double>> o;
      for (const OracleFrame& x : oracle) o.push_back({x.index, x.score.quality});
      const std::string p = (d / (args.plot_prefix + "self_check.png")).string();
      ok = plot_quality(quality, o, p) && ok;
      written.push_back(p);
    }
    if (!ok) {
      std::fprintf(stderr, "dvo_eval: cannot write the plots into %s\n", args.plots.c_str());
      return 1;
    }
    if (!args.quiet)
      for (const std::string& p : written) std::fprintf(stderr, "dvo_eval: wrote %s\n", p.c_str());
  }
  return 0;
}
