// dvo_eval: runs a .dvo model over a sequence with ground truth and reports the depth metrics
// (median-scaled AbsRel, SqRel, RMSE, RMSE log, delta < 1.25^k), the odometry metrics (ATE after
// Sim(3) alignment, RPE, the paper's ground-plane errors) and the run-time self-check's scores, as
// a markdown table on stdout, optionally JSON (--json), plots (--plots) and the raw predictions
// (--dump, what tests/python/eval_reference.py recomputes everything from); with --baselines the
// depth and motion baselines on the same frames, with --classical a classical two-view rotation
// estimate, and on sequences of known motion (--dataset visp) the drift and rotation rate per
// segment. docs/EVALUATION.md.
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <unistd.h>

#include "common/args.h"
#include "common/json.h"
#include "baselines.h"
#include "common/session.h"
#include "classical.h"
#include "dataset.h"
#include "dvo/dvo.h"
#include "dvo/kernels/reference.h"
#include "metrics.h"
#include "trajectory.h"

namespace fs = std::filesystem;
using namespace dvo::tools;

namespace {

constexpr const char* kProgram = "dvo_eval";
// Exit statuses: done, a file or a runtime call failed, bad arguments (--help included).
constexpr int kDone = 0, kFailed = 1, kBadArguments = 2;
constexpr double kDegPerRad = 57.29577951308232;

struct Args {
  std::string model;
  DatasetOptions data;
  std::string crop = "default", mode;
  double min_depth = 1e-3, max_depth = 0;  // 0: the dataset's default
  bool median_scaling = true;
  int threads = 2;
  long max_frames = -1;
  bool self_check = false, pose_refine = false, oracle = false, quiet = false, paper_pose = false;
  bool baselines = false, classical = false;
  std::string json, plots, plot_prefix, dump;
  int plot_frames = 4;
  // Another system's outputs instead of a model's: a TUM trajectory, a folder of depth PNGs.
  std::string estimate, depth_dir;
  double depth_dir_scale = 256.0;  // PNG value / scale = depth (dvo_run's convention)
  bool from_files() const { return !estimate.empty() || !depth_dir.empty(); }
};

constexpr const char* kUsage =
    "usage: dvo_eval (--model M.dvo | --estimate TRAJ.txt | --depth-dir DIR) --input DIR\n"
    "                [--dataset tum|bonn|kitti|nyu|ddad|folder|visp] [options]\n"
    "  data:    --split FILE (kitti)  --gt-depth DIR  --groundtruth TRAJ (TUM or KITTI format)\n"
    "           --sequence NAME (visp: mbt-cube, mire-2, cube, castel, castle-simu; DIR = ViSP-images)\n"
    "           --intrinsics FILE ('fx fy cx cy width height')  --depth-scale S (PNG value / S = m)\n"
    "           --max-dt S (timestamp association, default 0.02)  --mode stream|pairs|single\n"
    "  depth:   --min-depth M (default 0.001)  --max-depth M (default 10 indoor, 80 kitti, 200 ddad)\n"
    "           --crop none|garg|eigen|nyu (default garg for kitti, nyu for nyu)  --no-median-scaling\n"
    "  run:     --threads N  --max-frames N  --self-check (needs intrinsics)\n"
    "           --pose-refine (photometric refinement of the pose head's pose; needs intrinsics)\n"
    "           --paper-pose (the paper's pose head alone, not its antisymmetric two-way form)\n"
    "           --self-check-oracle (the self-check on ground-truth depth and poses; --model optional)\n"
    "  compare: --baselines (constant and row-prior depth, zero motion, constant velocity)\n"
    "           --classical (LK tracks + essential matrix rotation per frame pair; needs intrinsics)\n"
    "  files:   --estimate TRAJ.txt (another system's camera-to-world poses, TUM format, associated by\n"
    "           timestamp) and / or --depth-dir DIR (its depth PNGs: the image's name or NNNNNN.png by\n"
    "           frame index, value / --depth-dir-scale S = depth, default 256 as dvo_run writes; 0\n"
    "           invalid), scored as the model would be; not with --model\n"
    "  output:  --json FILE  --plots DIR [--plot-prefix P] [--plot-frames N]  --dump DIR  --quiet\n"
    "docs/EVALUATION.md describes the layouts and every metric.\n";

// What is scored, for the tables: the model file's stem, or the files given.
std::string model_label(const Args& args) {
  if (!args.model.empty()) return fs::path(args.model).stem().string();
  std::string label;
  if (!args.estimate.empty()) label = fs::path(args.estimate).filename().string();
  if (!args.depth_dir.empty())
    label += (label.empty() ? "" : " + ") + fs::path(args.depth_dir).filename().string() + "/";
  return label;
}

// False (the usage printed: exit 2) for bad arguments and --help.
bool parse_args(int argc, char** argv, Args* a) {
  ArgParser p(kProgram, kUsage);
  p.text("--model", &a->model).text("--dataset", &a->data.dataset).text("--input", &a->data.input);
  p.text("--sequence", &a->data.sequence).text("--split", &a->data.split).text("--gt-depth", &a->data.gt_depth).text("--groundtruth", &a->data.groundtruth);
  p.text("--intrinsics", &a->data.intrinsics).number("--depth-scale", &a->data.depth_scale);
  p.number("--max-dt", &a->data.max_dt).text("--mode", &a->mode);
  p.number("--min-depth", &a->min_depth).number("--max-depth", &a->max_depth).text("--crop", &a->crop);
  p.flag("--no-median-scaling", &a->median_scaling, false);
  p.number("--threads", &a->threads).number("--max-frames", &a->max_frames);
  p.flag("--self-check", &a->self_check).flag("--pose-refine", &a->pose_refine).flag("--self-check-oracle", &a->oracle);
  p.flag("--paper-pose", &a->paper_pose);
  p.flag("--baselines", &a->baselines).flag("--classical", &a->classical);
  p.text("--json", &a->json).text("--plots", &a->plots).text("--plot-prefix", &a->plot_prefix);
  p.number("--plot-frames", &a->plot_frames).text("--dump", &a->dump).flag("--quiet", &a->quiet);
  p.text("--estimate", &a->estimate).text("--depth-dir", &a->depth_dir).number("--depth-dir-scale", &a->depth_dir_scale);
  bool ok = p.parse(argc, argv) == ArgParser::Result::Ok;
  if (ok && a->data.input.empty()) {
    p.error("--input is required");
    ok = false;
  } else if (ok && !a->model.empty() && a->from_files()) {
    p.error("--estimate and --depth-dir score another system's outputs: give them without --model");
    ok = false;
  } else if (ok && a->model.empty() && !a->oracle && !a->from_files()) {
    p.error("--model, --estimate or --depth-dir is required (unless only --self-check-oracle runs)");
    ok = false;
  } else if (ok && a->model.empty() && !a->from_files() && (a->baselines || a->classical)) {
    p.error("--baselines and --classical need --model, --estimate or --depth-dir (they are scored beside them)");
    ok = false;
  } else if (ok && a->from_files() && (a->self_check || a->pose_refine || a->paper_pose || !a->dump.empty())) {
    p.error("--self-check, --pose-refine, --paper-pose and --dump are options of a model run, not of --estimate / --depth-dir");
    ok = false;
  } else if (ok && !(a->depth_dir_scale > 0)) {
    p.error("--depth-dir-scale must be positive");
    ok = false;
  }
  if (!ok) p.print_usage();
  return ok;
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

// The inverse-depth colour range of a ground truth: its 2nd and 98th percentiles over the valid
// pixels (false when none is valid).
bool inverse_depth_range(const cv::Mat& gt, const cv::Mat& valid, double* lo, double* hi) {
  std::vector<float> inv;
  for (int y = 0; y < gt.rows; ++y)
    for (int x = 0; x < gt.cols; ++x)
      if (valid.at<uint8_t>(y, x)) inv.push_back(1.0f / gt.at<float>(y, x));
  if (inv.empty()) return false;
  std::sort(inv.begin(), inv.end());
  *lo = inv[inv.size() / 50];
  *hi = inv[inv.size() * 49 / 50];
  return true;
}

// An aligned sensor depth against its image (docs/EVALUATION.md, "Real cameras (ViSP)"): the image
// with its edges (green) and the depth map's edges (red), and the image blended with the depth.
bool plot_alignment(const PlotFrame& f, const std::string& path) {
  cv::Mat grey, depth_edges, image_edges;
  cv::cvtColor(f.image, grey, cv::COLOR_BGR2GRAY);
  const double px = depth_edge_distance(grey, f.gt, &depth_edges, &image_edges);
  cv::Mat edges;
  cv::cvtColor(grey, edges, cv::COLOR_GRAY2BGR);
  edges.setTo(cv::Scalar(0, 200, 0), image_edges);
  edges.setTo(cv::Scalar(0, 0, 255), depth_edges);
  const cv::Mat valid = f.gt > 0;
  double lo = 0, hi = 1;
  if (!inverse_depth_range(f.gt, valid, &lo, &hi)) return false;
  cv::Mat blend;
  cv::addWeighted(f.image, 0.5, colour_depth(f.gt, lo, hi), 0.5, 0, blend);
  const int w = std::max(320, f.gt.cols);
  cv::Mat row;
  cv::hconcat(std::vector<cv::Mat>{with_title(edges, "image edges (green), depth edges (red)", w),
                                   with_title(blend, "image and aligned depth", w)},
              row);
  char caption[160];
  std::snprintf(caption, sizeof(caption), "frame %ld   depth edges to image edges: median %.2f px", f.index, px);
  cv::Mat out(row.rows + 22, row.cols, CV_8UC3, cv::Scalar(255, 255, 255));
  row.copyTo(out(cv::Rect(0, 22, row.cols, row.rows)));
  cv::putText(out, caption, cv::Point(4, 16), cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  return cv::imwrite(path, out);
}

bool plot_depth(const PlotFrame& f, const DepthParams& p, const std::string& path) {
  const Box b = crop_box(p.crop, f.gt.cols, f.gt.rows);
  cv::Mat valid(f.gt.size(), CV_8U, cv::Scalar(0));
  for (int y = std::max(0, b.y0); y < std::min(f.gt.rows, b.y1); ++y)
    for (int x = std::max(0, b.x0); x < std::min(f.gt.cols, b.x1); ++x) {
      const float g = f.gt.at<float>(y, x);
      if (g > p.min_depth && g < p.max_depth) valid.at<uint8_t>(y, x) = 255;
    }
  double lo, hi;
  if (!inverse_depth_range(f.gt, valid, &lo, &hi)) return false;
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
    char l[24];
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
    if (!read_ground_truth_depth(seq, f.gt_depth, &depth, error)) return false;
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

// ---- the run ----------------------------------------------------------------------------------

// The sequence and how it is scored.
struct Evaluation {
  Sequence seq;
  DepthParams dp;
  long n_frames = 0;          // after --max-frames
  std::vector<long> plot_at;  // the frames with a depth plot, ascending
};

// The crop, the depth range and the scaling: the flags, else the dataset's defaults.
int depth_params(const Args& args, const std::string& dataset, DepthParams* dp) {
  dp->min_depth = args.min_depth;
  dp->max_depth = args.max_depth > 0 ? args.max_depth : default_max_depth(dataset);
  dp->median_scaling = args.median_scaling;
  if (!parse_crop(args.crop == "default" ? default_crop(dataset) : args.crop, &dp->crop)) {
    std::fprintf(stderr, "dvo_eval: --crop must be none, garg, eigen or nyu\n");
    return kBadArguments;
  }
  if (!(dp->min_depth > 0) || !(dp->max_depth > dp->min_depth)) {
    std::fprintf(stderr, "dvo_eval: need 0 < --min-depth < --max-depth\n");
    return kBadArguments;
  }
  return kDone;
}

bool create_output_folders(const Args& args) {
  for (const std::string* dir : {&args.plots, &args.dump})
    if (!dir->empty()) {
      std::error_code ec;
      fs::create_directories(*dir, ec);
      if (ec) {
        std::fprintf(stderr, "dvo_eval: cannot create %s: %s\n", dir->c_str(), ec.message().c_str());
        return false;
      }
    }
  return true;
}

// Which frames get a depth plot: evenly spread over those with ground-truth depth.
std::vector<long> plot_frame_indices(const Args& args, const Sequence& seq, long n_frames) {
  std::vector<long> with_depth, plot_at;
  for (long i = 0; i < n_frames; ++i)
    if (!seq.frames[i].gt_depth.empty()) with_depth.push_back(i);
  if (args.plots.empty() || args.plot_frames <= 0 || with_depth.empty()) return plot_at;
  const int np = std::min<int>(args.plot_frames, with_depth.size());
  for (int k = 0; k < np; ++k) {
    // frames 1.. rather than 0 in stream mode (frame 0 is decoded against itself)
    const std::size_t j = np == 1 ? with_depth.size() / 2 : (with_depth.size() - 1) * (k + 1) / (np + 1) + 1;
    plot_at.push_back(with_depth[std::min(j, with_depth.size() - 1)]);
  }
  return plot_at;
}

int prepare(const Args& args, Evaluation* ev) {
  std::string error;
  if (!load_sequence(args.data, &ev->seq, &error)) {
    std::fprintf(stderr, "dvo_eval: %s\n", error.c_str());
    return kFailed;
  }
  if (!args.mode.empty() && !parse_mode(args.mode, &ev->seq.mode)) {
    std::fprintf(stderr, "dvo_eval: --mode must be stream, pairs or single\n");
    return kBadArguments;
  }
  if (const int rc = depth_params(args, ev->seq.dataset, &ev->dp)) return rc;
  const long size = static_cast<long>(ev->seq.frames.size());
  ev->n_frames = args.max_frames >= 0 ? std::min<long>(args.max_frames, size) : size;
  if (!create_output_folders(args)) return kFailed;
  ev->plot_at = plot_frame_indices(args, ev->seq, ev->n_frames);
  return kDone;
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
  double median_depth = NAN;     // the prediction's, at the model's resolution
  double spearman = NAN;         // with ground-truth depth
  double gt_median_depth = NAN;  // over the valid ground-truth pixels
  double edge_px = NAN;          // aligned sensor depth: depth_edge_distance to the image's edges
  DepthBaselineScores baselines;  // --baselines, with ground-truth depth
};

// What the model gave over the sequence (empty without --model).
struct StreamRun {
  std::vector<FrameRecord> records;
  std::vector<PlotFrame> plot_frames;
  std::vector<std::array<float, 16>> relative;  // T_prev_cur per frame, for --dump
  Trajectory trajectory;
  // --estimate: each record's camera-to-world pose, where the trajectory has one for its stamp.
  bool from_files = false;
  std::vector<Mat4> estimate;
  std::vector<char> has_estimate;
  dvo_model_info info{};
  dvo_arena_info arena{};
  bool self_check_on = false;
  Intrinsics model_k;  // what the self-check got, at the model's resolution
  double total_ms = 0;
  std::size_t next_plot = 0;  // into Evaluation::plot_at
  double mean_ms() const { return records.empty() ? 0.0 : total_ms / records.size(); }
};

// The sequence's images as the session takes them: BGR, at the first frame's size.
class FrameReader {
 public:
  bool start(const std::string& first) {
    const cv::Mat img = cv::imread(first, cv::IMREAD_COLOR);
    if (img.empty()) {
      std::fprintf(stderr, "dvo_eval: cannot read %s\n", first.c_str());
      return false;
    }
    width_ = img.cols;
    height_ = img.rows;
    return true;
  }

  bool read(const std::string& path, cv::Mat* img) const {
    *img = cv::imread(path, cv::IMREAD_COLOR);
    if (img->empty()) {
      std::fprintf(stderr, "dvo_eval: cannot read %s\n", path.c_str());
      return false;
    }
    if (img->cols != width_ || img->rows != height_) {
      cv::Mat r;
      cv::resize(*img, r, cv::Size(width_, height_), 0, 0, cv::INTER_LINEAR);
      *img = r;
    }
    if (!img->isContinuous()) *img = img->clone();
    return true;
  }

  int width() const { return width_; }
  int height() const { return height_; }

 private:
  int width_ = 0, height_ = 0;
};

bool start_session(const Args& args, const Sequence& seq, const FrameReader& reader, ModelSession* session) {
  SessionSettings s;
  s.threads = args.threads;
  s.input_width = reader.width();
  s.input_height = reader.height();
  s.pixel_format = DVO_PIXEL_BGR8;
  s.self_check = args.self_check;
  s.pose_refine = args.pose_refine;
  s.pose_symmetric = !args.paper_pose;
  s.intrinsics = seq.intrinsics;
  if (!seq.intrinsics_source.empty()) s.intrinsics_source = seq.intrinsics_source;
  s.intrinsics_hint = " (--intrinsics FILE 'fx fy cx cy width height', or intrinsics.txt in the sequence folder)";
  return session->start_session(s);
}

bool push(const ModelSession& session, const cv::Mat& img, dvo_frame_result* r) {
  const dvo_image image{img.data, img.cols, img.rows, static_cast<int>(img.step[0])};
  return check_status(kProgram, dvo_session_push_frame(session.session(), &image, r), "push_frame");
}

// A frame through the session as the mode wants it: next in the stream, or after a reset alone
// (single) or after the frame before it (pairs). *ms: the time it took, reading `prev` included.
bool push_in_mode(const ModelSession& session, const FrameReader& reader, Mode mode, const Frame& f,
                  const cv::Mat& img, dvo_frame_result* r, double* ms) {
  const auto t0 = std::chrono::steady_clock::now();
  if (mode != Mode::Stream) {
    dvo_session_reset(session.session());
    if (mode == Mode::Pairs && !f.prev_image.empty()) {
      cv::Mat prev;
      if (!reader.read(f.prev_image, &prev) || !push(session, prev, r)) return false;
    }
  }
  if (!push(session, img, r)) return false;
  *ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return true;
}

// The prediction and the ground truth of frame i as .npy files in the --dump folder.
bool dump_depth(const std::string& dir, long i, const cv::Mat& pred, const cv::Mat& gt) {
  char name[64];
  std::snprintf(name, sizeof(name), "pred_%06ld.npy", i);
  bool ok = write_npy((fs::path(dir) / name).string(), pred);
  std::snprintf(name, sizeof(name), "gt_%06ld.npy", i);
  ok = ok && write_npy((fs::path(dir) / name).string(), gt);
  if (!ok) std::fprintf(stderr, "dvo_eval: cannot write into %s\n", dir.c_str());
  return ok;
}

PlotFrame plot_frame(long i, const cv::Mat& img, const cv::Mat& gt, const cv::Mat& pred, const FrameRecord& rec,
                     const DepthParams& dp, const cv::Mat& confidence) {
  PlotFrame pf;
  pf.index = i;
  cv::resize(img, pf.image, gt.size(), 0, 0, cv::INTER_AREA);
  pf.gt = gt;
  pf.pred_scaled = pred * rec.scale;
  pf.pred_scaled = cv::min(cv::max(pf.pred_scaled, dp.min_depth), dp.max_depth);
  pf.abs_rel = rec.depth.abs_rel;
  if (!confidence.empty()) confidence.copyTo(pf.confidence);
  return pf;
}

// The median of a predicted depth map (finite, positive pixels), float [h][w].
double median_depth(const cv::Mat& depth) {
  std::vector<double> v;
  v.reserve(depth.total());
  for (int y = 0; y < depth.rows; ++y)
    for (int x = 0; x < depth.cols; ++x) {
      const float d = depth.at<float>(y, x);
      if (std::isfinite(d) && d > 0) v.push_back(d);
    }
  return median_value(std::move(v));
}

cv::Mat result_map(const dvo_frame_result& r, const float* map) {
  if (!map) return cv::Mat();
  return cv::Mat(r.depth_height, r.depth_width, CV_32F, const_cast<float*>(map),
                 std::size_t(r.depth_stride) * sizeof(float));
}

// Frame i's depth against its ground truth: the metrics into *rec, the arrays for --dump, the
// plot when i is one of Evaluation::plot_at. False when a file fails.
bool score_frame_depth(const Args& args, const Evaluation& ev, long i, const cv::Mat& img, const cv::Mat& pred_model,
                       const cv::Mat& confidence, FrameRecord* rec, StreamRun* run) {
  cv::Mat gt;
  std::string error;
  if (!read_ground_truth_depth(ev.seq, ev.seq.frames[i].gt_depth, &gt, &error)) {
    std::fprintf(stderr, "dvo_eval: %s\n", error.c_str());
    return false;
  }
  const cv::Mat pred = resize_depth(pred_model, gt.cols, gt.rows);
  rec->has_depth =
      depth_metrics(pred.ptr<float>(), gt.ptr<float>(), gt.cols, gt.rows, ev.dp, &rec->depth, &rec->scale, &rec->valid);
  std::vector<double> g, q;
  valid_depth_pairs(pred.ptr<float>(), gt.ptr<float>(), gt.cols, gt.rows, ev.dp, &g, &q);
  rec->spearman = spearman(q, g);
  rec->gt_median_depth = median_value(std::move(g));
  if (args.baselines) rec->baselines = depth_baselines(gt.ptr<float>(), gt.cols, gt.rows, ev.dp);
  if (ev.seq.depth_format == DepthFormat::VispBin && img.size() == gt.size()) {
    cv::Mat grey;
    cv::cvtColor(img, grey, cv::COLOR_BGR2GRAY);
    rec->edge_px = depth_edge_distance(grey, gt);
  }
  if (!args.dump.empty() && !dump_depth(args.dump, i, pred, gt)) return false;
  const std::vector<long>& at = ev.plot_at;
  if (run->next_plot < at.size() && at[run->next_plot] == i) {
    while (run->next_plot < at.size() && at[run->next_plot] == i) ++run->next_plot;
    if (rec->has_depth) run->plot_frames.push_back(plot_frame(i, img, gt, pred, *rec, ev.dp, confidence));
  }
  return true;
}

bool run_frame(const Args& args, const Evaluation& ev, const ModelSession& session, const FrameReader& reader, long i,
               StreamRun* run) {
  const Frame& f = ev.seq.frames[i];
  cv::Mat img;
  if (!reader.read(f.image, &img)) return false;
  dvo_frame_result r;
  FrameRecord rec;
  if (!push_in_mode(session, reader, ev.seq.mode, f, img, &r, &rec.ms)) return false;
  run->total_ms += rec.ms;
  rec.index = i;
  rec.stamp = f.stamp;
  rec.quality = r.quality;
  const cv::Mat depth = result_map(r, r.depth);
  rec.median_depth = median_depth(depth);
  std::array<float, 16> rel;
  std::copy(r.pose, r.pose + 16, rel.begin());
  run->relative.push_back(rel);
  run->trajectory.push(f.stamp, r.pose);
  if (!f.gt_depth.empty() && !score_frame_depth(args, ev, i, img, depth, result_map(r, r.confidence), &rec, run))
    return false;
  run->records.push_back(rec);
  return true;
}

// The model over the first n_frames frames.
bool run_model(const Args& args, const Evaluation& ev, StreamRun* run) {
  ModelSession session(kProgram);
  FrameReader reader;
  if (!session.open_model(args.model) || !reader.start(ev.seq.frames[0].image) ||
      !start_session(args, ev.seq, reader, &session))
    return false;
  run->info = session.info();
  run->arena = session.arena();
  run->self_check_on = args.self_check;
  run->model_k = session.model_intrinsics();
  const dvo_model_info& info = run->info;
  if (!args.quiet)
    std::fprintf(stderr, "dvo_eval: %s (%s) %dx%d on %s (%s, %ld frames, %s mode)%s%s\n", info.name, info.variant,
                 info.width, info.height, args.data.input.c_str(), ev.seq.dataset.c_str(), ev.n_frames,
                 mode_name(ev.seq.mode), run->self_check_on ? ", self-check on" : "",
                 args.pose_refine ? ", pose refinement on" : "");
  const bool progress = !args.quiet && isatty(fileno(stderr));
  for (long i = 0; i < ev.n_frames; ++i) {
    if (!run_frame(args, ev, session, reader, i, run)) return false;
    if (progress)
      std::fprintf(stderr, "\rdvo_eval: frame %ld/%ld  %.1f ms   ", i + 1, ev.n_frames, run->records.back().ms);
  }
  if (progress) std::fprintf(stderr, "\n");
  return true;
}

// --depth-dir: frame i's depth file, by the image's name or by index (dvo_run's NNNNNN.png).
std::string depth_file_for(const Args& args, const Frame& f, long i) {
  const fs::path dir(args.depth_dir);
  const fs::path by_name = dir / (fs::path(f.image).stem().string() + ".png");
  if (fs::exists(by_name)) return by_name.string();
  char name[32];
  std::snprintf(name, sizeof(name), "%06ld.png", i);
  return fs::exists(dir / name) ? (dir / name).string() : std::string();
}

bool read_depth_file(const std::string& path, double scale, cv::Mat* depth) {
  const cv::Mat raw = cv::imread(path, cv::IMREAD_ANYDEPTH | cv::IMREAD_GRAYSCALE);
  if (raw.empty()) {
    std::fprintf(stderr, "dvo_eval: cannot read the depth image %s (a 16- or 8-bit PNG)\n", path.c_str());
    return false;
  }
  raw.convertTo(*depth, CV_32F, 1.0 / scale);
  return true;
}

// --estimate / --depth-dir: another system's outputs scored on the sequence's frames as a model
// run's would be. Frames the trajectory has no pose for (by timestamp, --max-dt) and frames without
// a depth file are left out of their scores and counted.
bool run_files(const Args& args, const Evaluation& ev, StreamRun* run) {
  run->from_files = true;
  std::vector<int> match;
  std::vector<Mat4> poses;
  if (!args.estimate.empty()) {
    std::vector<double> stamps, frame_stamps;
    std::string format, error;
    if (!read_trajectory(args.estimate, &stamps, &poses, &format, &error)) {
      std::fprintf(stderr, "dvo_eval: --estimate: %s\n", error.c_str());
      return false;
    }
    for (long i = 0; i < ev.n_frames; ++i) frame_stamps.push_back(ev.seq.frames[i].stamp);
    match = associate(frame_stamps, stamps, args.data.max_dt);
  }
  FrameReader reader;
  if (!args.depth_dir.empty() && !reader.start(ev.seq.frames[0].image)) return false;
  long no_pose = 0, no_depth = 0;
  for (long i = 0; i < ev.n_frames; ++i) {
    const Frame& f = ev.seq.frames[i];
    FrameRecord rec;
    rec.index = i;
    rec.stamp = f.stamp;
    const bool pose = !match.empty() && match[i] >= 0;
    run->estimate.push_back(pose ? poses[match[i]] : identity4());
    run->has_estimate.push_back(pose);
    no_pose += !args.estimate.empty() && !pose;
    // The step from the previous frame, as a model run's T_prev_cur: NaN where either pose is
    // missing, so that no statistic counts it as standing still.
    std::array<float, 16> step;
    step.fill(i == 0 ? 0.0f : NAN);
    if (i == 0) step[0] = step[5] = step[10] = step[15] = 1.0f;
    if (i > 0 && pose && run->has_estimate[i - 1]) {
      const Mat4 m = multiply4(inverse_rigid(run->estimate[i - 1]), run->estimate[i]);
      std::copy(m.begin(), m.end(), step.begin());
    }
    run->relative.push_back(step);
    if (!args.depth_dir.empty() && !f.gt_depth.empty()) {
      const std::string file = depth_file_for(args, f, i);
      cv::Mat depth, img;
      if (file.empty()) {
        ++no_depth;
      } else {
        if (!read_depth_file(file, args.depth_dir_scale, &depth) || !reader.read(f.image, &img)) return false;
        rec.median_depth = median_depth(depth);
        if (!score_frame_depth(args, ev, i, img, depth, cv::Mat(), &rec, run)) return false;
      }
    }
    run->records.push_back(rec);
  }
  if (!args.quiet && (no_pose || no_depth))
    std::fprintf(stderr, "dvo_eval: scored without %ld frames' poses (no estimate within --max-dt %g s) and %ld "
                 "frames' depth (no file in %s)\n", no_pose, args.data.max_dt, no_depth,
                 args.depth_dir.empty() ? "--depth-dir" : args.depth_dir.c_str());
  return true;
}

// ---- scores -----------------------------------------------------------------------------------

// A segment of known motion (Sequence::segments), clipped to the frames run, scored: the model,
// with --baselines zero motion and (with ground truth) constant velocity, with --classical the
// classical estimate, and the ground truth's own motion when there is one.
struct SegmentScore {
  Segment seg;
  MotionStats model, zero, constant_velocity, classical, classical_rotation, truth;
  bool has_baselines = false, has_constant_velocity = false, has_classical = false, has_truth = false;
  int classical_failed = 0, rotation_failed = 0;  // steps without a classical pose (counted as no motion)
  double flow_median_px = NAN;    // median over the steps of the tracks' median displacement
};

struct Scores {
  std::vector<DepthMetrics> per_image;
  double scale_sum = 0;
  DepthMetrics depth;  // the mean over per_image
  double spearman = NAN;  // the mean over per_image of the rank correlation
  double edge_px = NAN;   // aligned sensor depth: the mean of the frames' depth_edge_distance
  OdometryMetrics odo;
  bool have_odo = false;
  std::vector<std::pair<long, double>> quality;  // (frame, the model's self-check quality)
  double q_sum = 0, q_min = 1e30;
  std::vector<OracleFrame> oracle;
  double o_sum = 0;
  // --baselines
  std::array<DepthMetrics, kNumDepthBaselines> base_depth{};  // means over their images
  std::array<int, kNumDepthBaselines> base_images{};
  double row_prior_spearman = NAN;
  OdometryMetrics zero_odo, constant_velocity_odo;
  bool have_base_odo = false;
  // --classical: per frame, the step from the frame before
  std::vector<ClassicalStep> classical;
  std::vector<SegmentScore> segments;
};

// The mean of the finite values (NaN when none).
double finite_mean(const std::vector<double>& v) {
  double sum = 0;
  int n = 0;
  for (double x : v)
    if (std::isfinite(x)) {
      sum += x;
      ++n;
    }
  return n ? sum / n : NAN;
}

void score_depth(const StreamRun& run, Scores* s) {
  std::vector<double> rho, row_rho, edge;
  std::array<std::vector<DepthMetrics>, kNumDepthBaselines> base;
  for (const FrameRecord& r : run.records)
    if (r.has_depth) {
      s->per_image.push_back(r.depth);
      s->scale_sum += r.scale;
      rho.push_back(r.spearman);
      edge.push_back(r.edge_px);
      row_rho.push_back(r.baselines.row_prior_spearman);
      for (int k = 0; k < kNumDepthBaselines; ++k)
        if (r.baselines.ok[k]) base[k].push_back(r.baselines.metrics[k]);
    }
  s->depth = mean_depth_metrics(s->per_image);
  s->spearman = finite_mean(rho);
  s->edge_px = finite_mean(edge);
  s->row_prior_spearman = finite_mean(row_rho);
  for (int k = 0; k < kNumDepthBaselines; ++k) {
    s->base_depth[k] = mean_depth_metrics(base[k]);
    s->base_images[k] = static_cast<int>(base[k].size());
  }
}

// Stream mode only: the other modes reset the session, so their poses do not chain.
void score_odometry(const Args& args, const Sequence& seq, const StreamRun& run, Scores* s) {
  if (run.records.empty() || seq.mode != Mode::Stream) return;
  std::vector<Mat4> est, gt;
  for (std::size_t i = 0; i < run.records.size(); ++i) {
    if (seq.frames[i].gt_pose < 0) continue;
    if (run.from_files && !run.has_estimate[i]) continue;
    est.push_back(run.from_files ? run.estimate[i] : run.trajectory.poses()[i]);
    gt.push_back(seq.gt_poses[seq.frames[i].gt_pose]);
  }
  s->have_odo = odometry_metrics(est, gt, &s->odo);
  if (s->have_odo && args.baselines) {
    s->have_base_odo = odometry_metrics(std::vector<Mat4>(gt.size(), identity4()), gt, &s->zero_odo) &&
                       odometry_metrics(chain_steps(constant_velocity_steps(steps_of(gt))), gt,
                                        &s->constant_velocity_odo);
  }
}

// --classical: every frame pair of the first n frames, at the images' resolution.
bool run_classical(const Sequence& seq, long n, std::vector<ClassicalStep>* out, std::string* error) {
  if (!seq.intrinsics.valid()) {
    *error = "--classical needs the intrinsics (--intrinsics FILE or the layout's intrinsics.txt)";
    return false;
  }
  cv::Size size;
  ClassicalOdometry odo(seq.intrinsics);
  for (long i = 0; i < n; ++i) {
    cv::Mat grey = cv::imread(seq.frames[i].image, cv::IMREAD_GRAYSCALE);
    if (grey.empty()) {
      *error = "cannot read " + seq.frames[i].image;
      return false;
    }
    if (i == 0) {
      size = grey.size();
      const Intrinsics& k = seq.intrinsics;
      odo = ClassicalOdometry(k.width > 0 ? scale_intrinsics(k, size.width, size.height) : k);
    } else if (grey.size() != size) {
      cv::resize(grey, grey, size, 0, 0, cv::INTER_AREA);
    }
    out->push_back(odo.push(grey));
  }
  return true;
}

void score_segment_classical(const std::vector<ClassicalStep>& classical, const std::vector<Mat4>* truth,
                             SegmentScore* sc) {
  std::vector<Mat4> steps, rotations;
  std::vector<double> flow;
  for (long i = sc->seg.first + 1; i <= sc->seg.last; ++i) {
    const ClassicalStep& c = classical[i];
    steps.push_back(c.ok ? c.T_prev_cur : identity4());
    rotations.push_back(c.rotation_ok ? c.R_prev_cur : identity4());
    sc->classical_failed += !c.ok;
    sc->rotation_failed += !c.rotation_ok;
    flow.push_back(c.flow_px);
  }
  sc->classical = motion_stats(steps, {}, truth);
  sc->classical_rotation = motion_stats(rotations, {}, truth);
  sc->flow_median_px = median_value(flow);
  sc->has_classical = true;
}

void score_segments(const Args& args, const Evaluation& ev, const StreamRun& run, Scores* s) {
  const Sequence& seq = ev.seq;
  if (seq.mode != Mode::Stream || run.records.empty()) return;
  for (const Segment& g : seq.segments) {
    SegmentScore sc;
    sc.seg = g;
    sc.seg.last = std::min<long>(g.last, static_cast<long>(run.records.size()) - 1);
    if (sc.seg.last <= g.first) continue;
    std::vector<Mat4> steps, truth;
    std::vector<double> depth, gt_depth;
    bool have_truth = true, have_gt_depth = true;
    for (long i = g.first + 1; i <= sc.seg.last; ++i) {
      Mat4 m;
      std::copy(run.relative[i].begin(), run.relative[i].end(), m.begin());
      steps.push_back(m);
      depth.push_back(run.records[i].median_depth);
      gt_depth.push_back(run.records[i].gt_median_depth);
      have_gt_depth = have_gt_depth && std::isfinite(gt_depth.back());
      const int a = seq.frames[i - 1].gt_pose, b = seq.frames[i].gt_pose;
      have_truth = have_truth && a >= 0 && b >= 0;
      if (have_truth) truth.push_back(multiply4(inverse_rigid(seq.gt_poses[a]), seq.gt_poses[b]));
    }
    if (!have_gt_depth) gt_depth.clear();
    const std::vector<Mat4>* gt = have_truth ? &truth : nullptr;
    sc.model = motion_stats(steps, depth, gt);
    if (have_truth) {
      sc.truth = motion_stats(truth, gt_depth, nullptr);
      sc.has_truth = true;
    }
    if (args.baselines) {
      sc.zero = motion_stats(std::vector<Mat4>(steps.size(), identity4()), depth, gt);
      sc.has_baselines = true;
      if (have_truth) {
        sc.constant_velocity = motion_stats(constant_velocity_steps(truth), gt_depth, gt);
        sc.has_constant_velocity = true;
      }
    }
    if (!s->classical.empty()) score_segment_classical(s->classical, gt, &sc);
    s->segments.push_back(sc);
  }
}

void score_self_check(const StreamRun& run, Scores* s) {
  for (const FrameRecord& r : run.records)
    if (r.quality >= 0) {
      s->quality.push_back({r.index, r.quality});
      s->q_sum += r.quality;
      s->q_min = std::min<double>(s->q_min, r.quality);
    }
}

bool score(const Args& args, const Evaluation& ev, const StreamRun& run, Scores* s) {
  score_depth(run, s);
  score_odometry(args, ev.seq, run, s);
  score_self_check(run, s);
  std::string error;
  if ((args.oracle && !run_oracle(ev.seq, ev.n_frames, &s->oracle, &error)) ||
      (args.classical && !run_classical(ev.seq, ev.n_frames, &s->classical, &error))) {
    std::fprintf(stderr, "dvo_eval: %s\n", error.c_str());
    return false;
  }
  score_segments(args, ev, run, s);
  for (const OracleFrame& o : s->oracle) s->o_sum += o.score.quality;
  return true;
}

// ---- the markdown report ----------------------------------------------------------------------

void print_depth_table(const Args& args, const DepthParams& dp, const Scores& s) {
  const DepthMetrics& d = s.depth;
  std::printf("| depth: %zu images, %s, %g < gt < %g m, crop %s | AbsRel | SqRel | RMSE | RMSE log | d<1.25 | "
              "d<1.25^2 | d<1.25^3 |\n|---|---|---|---|---|---|---|---|\n",
              s.per_image.size(), dp.median_scaling ? "median-scaled" : "unscaled", dp.min_depth, dp.max_depth,
              crop_name(dp.crop));
  std::printf("| %s | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f |\n\n",
              model_label(args).c_str(), d.abs_rel, d.sq_rel, d.rmse, d.rmse_log,
              d.a1, d.a2, d.a3);
}

void print_odometry_table(const Args& args, const OdometryMetrics& odo) {
  std::printf("| odometry: %d poses, Sim(3)-aligned | ATE RMSE (m) | ATE SE(3) (m) | RPE trans RMSE (m) | RPE rot "
              "RMSE (deg) | ground-plane trans (m) | ground-plane rot (deg) | scale |\n|---|---|---|---|---|---|---|---|\n",
              odo.poses);
  std::printf("| %s | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f | %.4g |\n\n",
              model_label(args).c_str(), odo.ate_rmse, odo.ate_se3_rmse, odo.rpe_trans_rmse,
              odo.rpe_rot_rmse_deg, odo.ground_trans_mean, odo.ground_rot_mean_deg, odo.scale);
}

void print_self_check_table(const Scores& s) {
  std::printf("| self-check | frames | mean quality | min quality |\n|---|---|---|---|\n");
  if (!s.quality.empty())
    std::printf("| model depth and pose | %zu | %.4f | %.4f |\n", s.quality.size(), s.q_sum / s.quality.size(),
                s.q_min);
  if (!s.oracle.empty()) {
    double m = 1e30;
    for (const OracleFrame& o : s.oracle) m = std::min<double>(m, o.score.quality);
    std::printf("| ground-truth depth and pose | %zu | %.4f | %.4f |\n", s.oracle.size(), s.o_sum / s.oracle.size(), m);
  }
  std::printf("\n");
}

// A number for the tables; "n/a" when not finite.
std::string cell(double v, const char* format = "%.4f") {
  if (!std::isfinite(v)) return "n/a";
  char b[64];
  std::snprintf(b, sizeof(b), format, v);
  return b;
}



void print_depth_row(const std::string& label, const DepthMetrics& d, double rho) {
  std::printf("| %s | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f | %.4f | %s |\n", label.c_str(), d.abs_rel, d.sq_rel, d.rmse,
              d.rmse_log, d.a1, d.a2, d.a3, cell(rho).c_str());
}

// --baselines: the model and the depth baselines, with the rank correlation.
void print_depth_baselines_table(const Args& args, const DepthParams& dp, const Scores& s) {
  std::printf("| depth against baselines: %zu images, %g < gt < %g m, crop %s | AbsRel | SqRel | RMSE | RMSE log | "
              "d<1.25 | d<1.25^2 | d<1.25^3 | Spearman |\n|---|---|---|---|---|---|---|---|---|\n",
              s.per_image.size(), dp.min_depth, dp.max_depth, crop_name(dp.crop));
  print_depth_row(model_label(args) + (dp.median_scaling ? ", median-scaled" : ", unscaled"), s.depth, s.spearman);
  for (int k = 0; k < kNumDepthBaselines; ++k)
    if (s.base_images[k] > 0)
      print_depth_row(kDepthBaselineLabels[k], s.base_depth[k], k == kRowPrior ? s.row_prior_spearman : NAN);
  std::printf("\n");
}

void print_odometry_row(const std::string& label, const OdometryMetrics& o) {
  std::printf("| %s | %.4f | %.4f | %.4f | %.4f | %.4g |\n", label.c_str(), o.ate_rmse, o.ate_se3_rmse, o.rpe_trans_rmse,
              o.rpe_rot_rmse_deg, o.scale);
}

void print_odometry_baselines_table(const Args& args, const Scores& s) {
  std::printf("| odometry against baselines: %d poses | ATE Sim(3) (m) | ATE SE(3) (m) | RPE trans RMSE (m) | "
              "RPE rot RMSE (deg) | Sim(3) scale |\n|---|---|---|---|---|---|\n",
              s.odo.poses);
  print_odometry_row(model_label(args), s.odo);
  print_odometry_row("zero motion", s.zero_odo);
  print_odometry_row("constant velocity (the ground truth's previous step)", s.constant_velocity_odo);
  std::printf("\n");
}

void print_motion_row(const std::string& label, const MotionStats& m) {
  std::printf("| %s | %s | %s | %s | %s | %s | %s | %s |\n", label.c_str(), cell(m.rot_mean_deg).c_str(),
              cell(m.rot_median_deg).c_str(), cell(m.rot_max_deg).c_str(), cell(m.trans_rel_mean, "%.5f").c_str(),
              cell(m.acc_rot_deg).c_str(), cell(m.acc_trans_rel, "%.5f").c_str(), cell(m.rot_err_mean_deg).c_str());
}

// Sequences of known motion: per segment, the steps' rotation and translation (in units of the
// frame's median depth), accumulated over the segment, and with ground truth the rotation error.
void print_segment_tables(const Args& args, const Scores& s) {
  for (const SegmentScore& g : s.segments) {
    std::printf("| motion, %s: %d steps (frames %ld-%ld) | rot/step mean (deg) | rot/step median (deg) | "
                "rot/step max (deg) | trans/step mean (x depth) | accumulated rot (deg) | accumulated trans "
                "(x depth) | rot error/step (deg) |\n|---|---|---|---|---|---|---|---|\n",
                g.seg.name.c_str(), g.model.steps, g.seg.first, g.seg.last);
    print_motion_row(model_label(args), g.model);
    if (g.has_baselines) print_motion_row("zero motion", g.zero);
    if (g.has_constant_velocity) print_motion_row("constant velocity (the ground truth's previous step)", g.constant_velocity);
    if (g.has_classical) {
      char label[160];
      std::snprintf(label, sizeof(label), "classical, essential matrix (median flow %.2f px; %d steps failed)",
                    g.flow_median_px, g.classical_failed);
      print_motion_row(label, g.classical);
      std::snprintf(label, sizeof(label), "classical, rotation only (%d steps failed)", g.rotation_failed);
      print_motion_row(label, g.classical_rotation);
    }
    if (g.has_truth) print_motion_row("ground truth", g.truth);
    std::printf("\n");
  }
}

void print_markdown(const Args& args, const Evaluation& ev, const StreamRun& run, const Scores& s) {
  const dvo_model_info& info = run.info;
  const std::string subject = !args.model.empty()  ? fs::path(args.model).filename().string()
                              : args.from_files() ? model_label(args)
                                                  : std::string("(no model)");
  std::printf("## dvo_eval: %s on %s\n\n", subject.c_str(), args.data.input.c_str());
  std::printf("dataset %s, %ld frames, %s mode", ev.seq.dataset.c_str(), ev.n_frames, mode_name(ev.seq.mode));
  if (!args.model.empty())
    std::printf(", model %s (%s) at %dx%d, %d threads, %.1f ms/frame", info.name, info.variant, info.width, info.height,
                args.threads, run.mean_ms());
  std::printf("\n\n");
  if (!ev.seq.note.empty()) std::printf("sequence: %s\n\n", ev.seq.note.c_str());
  if (!s.per_image.empty()) print_depth_table(args, ev.dp, s);
  if (!s.per_image.empty() && args.baselines) print_depth_baselines_table(args, ev.dp, s);
  if (s.have_odo) print_odometry_table(args, s.odo);
  if (s.have_base_odo) print_odometry_baselines_table(args, s);
  print_segment_tables(args, s);
  if (!s.quality.empty() || !s.oracle.empty()) print_self_check_table(s);
  if (run.self_check_on && s.quality.empty())
    std::printf("self-check: no frame had a previous frame (%s mode)\n\n", mode_name(ev.seq.mode));
}

// ---- the JSON report (--json) -----------------------------------------------------------------

// Every number with 17 significant digits: tests/python/test_eval_crosscheck.py compares them to
// 1e-6 relative, and scripts read them back.
constexpr int kJsonDigits = 17;
constexpr Json::Layout kOneLine = Json::Layout::OneLine;

void depth_metrics_json(Json& j, const DepthMetrics& m) {
  for (int k = 0; k < kNumDepthMetrics; ++k) j.num(kDepthMetricNames[k], depth_metric(m, k));
}

void model_info_json(Json& j, const Args& args, const StreamRun& run) {
  const dvo_model_info& info = run.info;
  j.begin_object("model_info", kOneLine).str("name", info.name).str("variant", info.variant);
  j.integer("width", info.width).integer("height", info.height).integer("threads", args.threads);
  j.boolean("pose_refine", args.pose_refine).boolean("pose_symmetric", !args.paper_pose).integer("arena_bytes", (long long)run.arena.arena_bytes);
  j.num("mean_ms", run.mean_ms()).end_object();
}

void depth_json(Json& j, const DepthParams& dp, const Scores& s) {
  j.begin_object("depth", kOneLine).integer("images", (long long)s.per_image.size());
  j.num("min_depth", dp.min_depth).num("max_depth", dp.max_depth).str("crop", crop_name(dp.crop));
  j.boolean("median_scaling", dp.median_scaling);
  if (!s.per_image.empty()) {
    depth_metrics_json(j, s.depth);
    j.num("median_scale_mean", s.scale_sum / s.per_image.size()).num("spearman", s.spearman);
    j.num("edge_px_mean", s.edge_px);
  }
  j.end_object();
}

void odometry_object_json(Json& j, const char* key, const OdometryMetrics& o) {
  j.begin_object(key, kOneLine).integer("poses", o.poses).integer("pairs", o.pairs).num("scale", o.scale);
  j.num("ate_rmse", o.ate_rmse).num("ate_mean", o.ate_mean).num("ate_median", o.ate_median);
  j.num("ate_se3_rmse", o.ate_se3_rmse);
  j.num("rpe_trans_rmse", o.rpe_trans_rmse).num("rpe_trans_mean", o.rpe_trans_mean);
  j.num("rpe_rot_rmse_deg", o.rpe_rot_rmse_deg).num("rpe_rot_mean_deg", o.rpe_rot_mean_deg);
  j.num("ground_scale", o.ground_scale).num("ground_trans_mean", o.ground_trans_mean);
  j.num("ground_rot_mean_deg", o.ground_rot_mean_deg).end_object();
}

void odometry_json(Json& j, const Scores& s) {
  if (!s.have_odo) {
    j.null("odometry");
    return;
  }
  odometry_object_json(j, "odometry", s.odo);
}

void baselines_json(Json& j, const Args& args, const Scores& s) {
  if (!args.baselines) {
    j.null("baselines");
    return;
  }
  j.begin_object("baselines").begin_object("depth");
  for (int k = 0; k < kNumDepthBaselines; ++k) {
    j.begin_object(kDepthBaselineKeys[k], kOneLine).integer("images", s.base_images[k]);
    if (s.base_images[k] > 0) depth_metrics_json(j, s.base_depth[k]);
    j.num("spearman", k == kRowPrior ? s.row_prior_spearman : NAN).end_object();
  }
  j.end_object();
  if (s.have_base_odo) {
    j.begin_object("odometry");
    odometry_object_json(j, "zero_motion", s.zero_odo);
    odometry_object_json(j, "constant_velocity", s.constant_velocity_odo);
    j.end_object();
  } else {
    j.null("odometry");
  }
  j.end_object();
}

void motion_json(Json& j, const char* key, const MotionStats& m) {
  j.begin_object(key, kOneLine).integer("steps", m.steps).num("rot_mean_deg", m.rot_mean_deg);
  j.num("rot_median_deg", m.rot_median_deg).num("rot_max_deg", m.rot_max_deg);
  j.num("trans_rel_mean", m.trans_rel_mean).num("trans_rel_max", m.trans_rel_max);
  j.num("acc_rot_deg", m.acc_rot_deg).num("acc_trans_rel", m.acc_trans_rel);
  j.num("rot_err_mean_deg", m.rot_err_mean_deg).end_object();
}

void segments_json(Json& j, const Scores& s) {
  j.begin_array("segments");
  for (const SegmentScore& g : s.segments) {
    j.begin_object().str("name", g.seg.name).integer("first", g.seg.first).integer("last", g.seg.last);
    j.boolean("still", g.seg.still);
    motion_json(j, "model", g.model);
    if (g.has_baselines) motion_json(j, "zero_motion", g.zero);
    if (g.has_constant_velocity) motion_json(j, "constant_velocity", g.constant_velocity);
    if (g.has_classical) {
      motion_json(j, "classical", g.classical);
      motion_json(j, "classical_rotation", g.classical_rotation);
      j.integer("classical_failed", g.classical_failed).integer("classical_rotation_failed", g.rotation_failed);
      j.num("classical_flow_median_px", g.flow_median_px);
    }
    if (g.has_truth) motion_json(j, "ground_truth", g.truth);
    j.end_object();
  }
  j.end_array();
}

void self_check_json(Json& j, const StreamRun& run, const Scores& s) {
  if (!run.self_check_on) {
    j.null("self_check");
    return;
  }
  const Intrinsics& k = run.model_k;
  j.begin_object("self_check", kOneLine).num("fx", k.fx).num("fy", k.fy).num("cx", k.cx).num("cy", k.cy);
  j.integer("frames", (long long)s.quality.size());
  j.num("mean_quality", s.quality.empty() ? NAN : s.q_sum / s.quality.size()).end_object();
}

void oracle_json(Json& j, const Args& args, const Scores& s) {
  if (!args.oracle) {
    j.null("self_check_oracle");
    return;
  }
  j.begin_object("self_check_oracle", kOneLine).integer("frames", (long long)s.oracle.size());
  j.num("mean_quality", s.oracle.empty() ? NAN : s.o_sum / s.oracle.size()).begin_array("per_frame");
  for (const OracleFrame& o : s.oracle) {
    j.begin_object().integer("index", o.index).num("quality", o.score.quality);
    j.num("valid_fraction", o.score.valid_fraction).num("photometric", o.score.photometric);
    j.num("ddiff", o.score.ddiff).num("consistent_fraction", o.score.consistent_fraction).end_object();
  }
  j.end_array().end_object();
}

void per_frame_json(Json& j, const StreamRun& run, const Scores& s) {
  j.begin_array("per_frame");
  for (std::size_t i = 0; i < run.records.size(); ++i) {
    const FrameRecord& r = run.records[i];
    Mat4 step;
    std::copy(run.relative[i].begin(), run.relative[i].end(), step.begin());
    j.begin_object(nullptr, kOneLine).integer("index", r.index).num("stamp", r.stamp).num("ms", r.ms);
    j.num("quality", r.quality).num("median_depth", r.median_depth);
    j.num("rot_deg", rotation_angle(step) * kDegPerRad);
    if (r.has_depth) {
      j.num("scale", r.scale).integer("valid_pixels", r.valid);
      depth_metrics_json(j, r.depth);
      j.num("spearman", r.spearman).num("edge_px", r.edge_px);
    }
    if (i < s.classical.size()) {
      const ClassicalStep& c = s.classical[i];
      j.boolean("classical_ok", c.ok).integer("classical_tracks", c.tracks).num("classical_flow_px", c.flow_px);
      j.num("classical_rot_deg", c.ok ? rotation_angle(c.T_prev_cur) * kDegPerRad : NAN);
      j.num("classical_rotation_only_deg", c.rotation_ok ? rotation_angle(c.R_prev_cur) * kDegPerRad : NAN);
    }
    j.end_object();
  }
  j.end_array();
}

bool write_json_report(const Args& args, const Evaluation& ev, const StreamRun& run, const Scores& s) {
  Json j(Json::Layout::Pretty, kJsonDigits);
  j.begin_object().str("model", args.model).str("input", args.data.input).str("dataset", ev.seq.dataset);
  j.str("mode", mode_name(ev.seq.mode)).integer("frames", ev.n_frames);
  if (!args.data.sequence.empty()) j.str("sequence", args.data.sequence).str("sequence_note", ev.seq.note);
  const Intrinsics& k = ev.seq.intrinsics;
  if (k.valid()) {
    j.begin_object("intrinsics", kOneLine).num("fx", k.fx).num("fy", k.fy).num("cx", k.cx).num("cy", k.cy);
    j.integer("width", k.width).integer("height", k.height).str("source", ev.seq.intrinsics_source).end_object();
  } else {
    j.null("intrinsics");
  }
  if (!args.model.empty()) model_info_json(j, args, run);
  if (!args.estimate.empty()) j.str("estimate", args.estimate);
  if (!args.depth_dir.empty()) j.str("depth_dir", args.depth_dir).num("depth_dir_scale", args.depth_dir_scale);
  depth_json(j, ev.dp, s);
  odometry_json(j, s);
  self_check_json(j, run, s);
  oracle_json(j, args, s);
  baselines_json(j, args, s);
  segments_json(j, s);
  per_frame_json(j, run, s);
  j.end_object();
  std::ofstream out(args.json);
  out << j.text() << "\n";
  if (!out) std::fprintf(stderr, "dvo_eval: cannot write %s\n", args.json.c_str());
  return bool(out);
}

// ---- the raw predictions (--dump, what tests/python/eval_reference.py reads) --------------------

bool write_relative_poses(const fs::path& file, const StreamRun& run) {
  FILE* f = std::fopen(file.c_str(), "w");
  if (!f) return false;
  std::fprintf(f, "# index timestamp T_prev_cur (16 floats, row-major, as dvo_frame_result.pose)\n");
  for (std::size_t i = 0; i < run.relative.size(); ++i) {
    std::fprintf(f, "%zu %.17g", i, run.records[i].stamp);
    for (float v : run.relative[i]) std::fprintf(f, " %.9g", v);
    std::fprintf(f, "\n");
  }
  std::fclose(f);
  return true;
}

// meta.json: the settings and the files dump_depth wrote. (Unchecked, as it always was: the .npy
// files beside it have been written by then.)
void write_dump_meta(const fs::path& file, const Evaluation& ev, const StreamRun& run) {
  const Sequence& seq = ev.seq;
  Json m(Json::Layout::Pretty, kJsonDigits);
  m.begin_object().str("dataset", seq.dataset).str("mode", mode_name(seq.mode));
  m.num("min_depth", ev.dp.min_depth).num("max_depth", ev.dp.max_depth).str("crop", crop_name(ev.dp.crop));
  m.boolean("median_scaling", ev.dp.median_scaling);
  m.str("groundtruth", seq.gt_pose_file.empty() ? "" : fs::absolute(seq.gt_pose_file).string());
  m.str("groundtruth_format", seq.gt_pose_format).str("association", seq.association).num("max_dt", seq.max_dt);
  m.begin_array("depth_frames", kOneLine);
  for (const FrameRecord& r : run.records)
    if (!seq.frames[r.index].gt_depth.empty()) {
      char name[64];
      std::snprintf(name, sizeof(name), "%06ld", r.index);
      m.begin_object().integer("index", r.index);
      m.str("pred", std::string("pred_") + name + ".npy").str("gt", std::string("gt_") + name + ".npy").end_object();
    }
  m.end_array().end_object();
  std::ofstream(file) << m.text() << "\n";
}

bool write_dump(const Args& args, const Evaluation& ev, const StreamRun& run) {
  const fs::path d(args.dump);
  if (!write_relative_poses(d / "relative_poses.txt", run)) {
    std::fprintf(stderr, "dvo_eval: cannot write into %s\n", args.dump.c_str());
    return false;
  }
  write_dump_meta(d / "meta.json", ev, run);
  return true;
}

// ---- plots (--plots) --------------------------------------------------------------------------

bool write_plots(const Args& args, const Evaluation& ev, const StreamRun& run, const Scores& s) {
  const fs::path d(args.plots);
  bool ok = true;
  std::vector<std::string> written;
  if (s.have_odo) {
    const std::string p = (d / (args.plot_prefix + "trajectory.png")).string();
    ok = plot_trajectory(s.odo, "top view: x-z plane of the first camera (y down)", p) && ok;
    written.push_back(p);
  }
  for (const PlotFrame& pf : run.plot_frames) {
    char name[64];
    std::snprintf(name, sizeof(name), "depth_%06ld.png", pf.index);
    const std::string p = (d / (args.plot_prefix + name)).string();
    ok = plot_depth(pf, ev.dp, p) && ok;
    written.push_back(p);
    if (ev.seq.depth_format == DepthFormat::VispBin && pf.image.size() == pf.gt.size()) {
      std::snprintf(name, sizeof(name), "align_%06ld.png", pf.index);
      const std::string a = (d / (args.plot_prefix + name)).string();
      ok = plot_alignment(pf, a) && ok;
      written.push_back(a);
    }
  }
  if (!s.quality.empty() || !s.oracle.empty()) {
    std::vector<std::pair<long, double>> o;
    for (const OracleFrame& x : s.oracle) o.push_back({x.index, x.score.quality});
    const std::string p = (d / (args.plot_prefix + "self_check.png")).string();
    ok = plot_quality(s.quality, o, p) && ok;
    written.push_back(p);
  }
  if (!ok) {
    std::fprintf(stderr, "dvo_eval: cannot write the plots into %s\n", args.plots.c_str());
    return false;
  }
  if (!args.quiet)
    for (const std::string& p : written) std::fprintf(stderr, "dvo_eval: wrote %s\n", p.c_str());
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  if (!parse_args(argc, argv, &args)) return kBadArguments;
  Evaluation ev;
  if (const int rc = prepare(args, &ev)) return rc;
  StreamRun run;
  if (!args.model.empty() && !run_model(args, ev, &run)) return kFailed;
  if (args.from_files() && !run_files(args, ev, &run)) return kFailed;
  Scores scores;
  if (!score(args, ev, run, &scores)) return kFailed;
  print_markdown(args, ev, run, scores);
  if (!args.json.empty() && !write_json_report(args, ev, run, scores)) return kFailed;
  if (!args.dump.empty() && !write_dump(args, ev, run)) return kFailed;
  if (!args.plots.empty() && !write_plots(args, ev, run, scores)) return kFailed;
  return kDone;
}
