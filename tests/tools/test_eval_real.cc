// The pieces of dvo_eval's real-camera evaluation (docs/EVALUATION.md, "Real cameras (ViSP)") on
// data made here, with answers worked out by hand: ViSP's XML calibration, 4x4 matrix and raw
// depth files, the depth-to-image alignment (identity, a known baseline with an occlusion, a tilted
// plane, a distorted deprojection), the edge check of an alignment, Spearman's rank correlation,
// the depth baselines, the motion statistics and baselines, the SE(3) ATE and the classical
// rotation on an image warped by a known rotation. The last test reads the visp-images-data
// package (scripts/setup.sh installs it) and fails without it.
#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "baselines.h"
#include "classical.h"
#include "dataset.h"
#include "metrics.h"
#include "visp.h"

namespace fs = std::filesystem;
using namespace dvo::tools;

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr const char* kVispRoot = "/usr/share/visp-images-data/ViSP-images";

fs::path temp_dir() {
  const fs::path d = fs::temp_directory_path() / ("dvo_test_eval_real_" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d;
}

void write_text(const fs::path& p, const std::string& text) { std::ofstream(p) << text; }

void put_le(std::ofstream& f, uint32_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) f.put(static_cast<char>((v >> (8 * i)) & 0xff));
}

// A raw map in ViSP's .bin format.
void write_depth_bin(const fs::path& p, const cv::Mat& raw) {
  std::ofstream f(p, std::ios::binary);
  put_le(f, raw.rows, 4);
  put_le(f, raw.cols, 4);
  for (int y = 0; y < raw.rows; ++y)
    for (int x = 0; x < raw.cols; ++x) put_le(f, raw.at<uint16_t>(y, x), 2);
}

Mat4 rotation_y(double deg) {
  const double a = deg * kPi / 180, c = std::cos(a), s = std::sin(a);
  return {c, 0, s, 0, 0, 1, 0, 0, -s, 0, c, 0, 0, 0, 0, 1};
}

Mat4 translation(double x, double y, double z) {
  Mat4 t = identity4();
  t[3] = x;
  t[7] = y;
  t[11] = z;
  return t;
}

DepthAlignment pinhole_pair(double f, int w, int h) {
  DepthAlignment a;
  a.depth = Intrinsics{f, f, (w - 1) / 2.0, (h - 1) / 2.0, w, h};
  a.color = a.depth;
  a.unit = 0.001;
  return a;
}

// ---- ViSP's files -------------------------------------------------------------------------------

TEST(VispFormats, CameraXmlGivesTheFourParameters) {
  const fs::path p = temp_dir() / "cam.xml";
  write_text(p, "<?xml version=\"1.0\"?>\n<conf>\n  <klt><px>1</px></klt>\n  <camera>\n    <u0>338.5</u0>\n"
                "    <v0> 234.25 </v0>\n    <px>547.75</px>\n    <py>542.0</py>\n  </camera>\n</conf>\n");
  Intrinsics k;
  std::string error;
  ASSERT_TRUE(read_visp_camera_xml(p.string(), &k, &error)) << error;
  EXPECT_EQ(k.fx, 547.75);
  EXPECT_EQ(k.fy, 542.0);
  EXPECT_EQ(k.cx, 338.5);
  EXPECT_EQ(k.cy, 234.25);
  EXPECT_EQ(k.width, 0);  // not in the file

  write_text(p, "<conf><camera><px>500</px><py>500</py><u0>320</u0></camera></conf>");
  EXPECT_FALSE(read_visp_camera_xml(p.string(), &k, &error));
  EXPECT_NE(error.find("<v0>"), std::string::npos) << error;
  write_text(p, "<conf><klt/></conf>");
  EXPECT_FALSE(read_visp_camera_xml(p.string(), &k, &error));
  EXPECT_NE(error.find("no <camera>"), std::string::npos) << error;
  EXPECT_FALSE(read_visp_camera_xml((temp_dir() / "missing.xml").string(), &k, &error));
}

TEST(VispFormats, MatrixNeedsSixteenNumbers) {
  const fs::path p = temp_dir() / "m.txt";
  write_text(p, "1 0 0 -0.5\n0 1 0 0.25\n0 0 1 2\n0 0 0 1\n");
  Mat4 m;
  std::string error;
  ASSERT_TRUE(read_matrix4(p.string(), &m, &error)) << error;
  EXPECT_EQ(m[3], -0.5);
  EXPECT_EQ(m[7], 0.25);
  EXPECT_EQ(m[11], 2.0);
  EXPECT_EQ(m[15], 1.0);
  write_text(p, "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n");
  EXPECT_FALSE(read_matrix4(p.string(), &m, &error));
  EXPECT_NE(error.find("16 numbers"), std::string::npos);
}

TEST(VispFormats, DepthBinIsHeightWidthThenLittleEndianShorts) {
  cv::Mat raw(3, 4, CV_16U);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 4; ++x) raw.at<uint16_t>(y, x) = static_cast<uint16_t>(1000 * y + x + 60000 * (x == 3));
  const fs::path p = temp_dir() / "d.bin";
  write_depth_bin(p, raw);
  EXPECT_EQ(fs::file_size(p), 8u + 3 * 4 * 2);
  cv::Mat back;
  std::string error;
  ASSERT_TRUE(read_visp_depth_bin(p.string(), &back, &error)) << error;
  ASSERT_EQ(back.rows, 3);
  ASSERT_EQ(back.cols, 4);
  EXPECT_EQ(cv::countNonZero(back != raw), 0);
  EXPECT_EQ(back.at<uint16_t>(2, 3), 2000 + 3 + 60000);
  // one byte short: refused, with the expected layout in the message
  std::string bytes;
  {
    std::ifstream in(p, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  write_text(p, bytes.substr(0, bytes.size() - 1));
  EXPECT_FALSE(read_visp_depth_bin(p.string(), &back, &error));
  EXPECT_NE(error.find("uint32 height"), std::string::npos) << error;
}

// ---- alignment ----------------------------------------------------------------------------------

TEST(DepthAlignment, IdentityKeepsEveryPixel) {
  const DepthAlignment a = pinhole_pair(100, 16, 12);
  cv::Mat raw(12, 16, CV_16U, cv::Scalar(1500));
  raw(cv::Rect(5, 4, 3, 2)).setTo(700);  // a near box
  raw.at<uint16_t>(0, 0) = 0;            // no measurement
  const cv::Mat d = align_depth_to_color(raw, a);
  for (int y = 0; y < 12; ++y)
    for (int x = 0; x < 16; ++x) EXPECT_NEAR(d.at<float>(y, x), raw.at<uint16_t>(y, x) * 0.001, 1e-6) << x << "," << y;
}

TEST(DepthAlignment, BaselineShiftsByDisparityAndTheNearSurfaceWins) {
  // The depth camera 5 cm to the left of the image camera (X_color = X_depth - (0.05, 0, 0)): a
  // wall at 1 m moves f b / z = 5 px to the left, a box at 0.5 m 10 px, over the wall.
  DepthAlignment a = pinhole_pair(100, 40, 10);
  a.color_from_depth = translation(-0.05, 0, 0);
  cv::Mat raw(10, 40, CV_16U, cv::Scalar(1000));
  raw(cv::Rect(20, 0, 4, 10)).setTo(500);
  const cv::Mat d = align_depth_to_color(raw, a);
  for (int x = 0; x < 40; ++x) {
    const float v = d.at<float>(5, x);
    if (x >= 10 && x <= 13) EXPECT_NEAR(v, 0.5, 1e-6) << x;  // the box, 20-23 moved by 10
    else if (x >= 35) EXPECT_EQ(v, 0.0f) << x;                // no wall point reaches here
    else if (x >= 15 && x <= 18) EXPECT_EQ(v, 0.0f) << x;     // behind the box in the depth camera
    else EXPECT_NEAR(v, 1.0, 1e-6) << x;
  }
  // Mirrored (the depth camera to the right): the wall points that land on the box's pixels are
  // splatted after the box, so only the z-buffer keeps the box.
  a.color_from_depth = translation(0.05, 0, 0);
  const cv::Mat m = align_depth_to_color(raw, a);
  for (int x = 0; x < 40; ++x) {
    const float v = m.at<float>(5, x);
    if (x >= 30 && x <= 33) EXPECT_NEAR(v, 0.5, 1e-6) << x;
    else if (x <= 4 || (x >= 25 && x <= 28)) EXPECT_EQ(v, 0.0f) << x;
    else EXPECT_NEAR(v, 1.0, 1e-6) << x;
  }
}

TEST(DepthAlignment, TiltedPlaneMatchesItsAnalyticDepth) {
  // The plane Z = 1 + 0.5 Y in the depth camera, seen by an image camera with other intrinsics
  // whose centre is at (-0.02, 0.01, 0) in the depth camera (X_c = X_d + t, t = (0.02, -0.01, 0)):
  // n . X_c = d + n . t with n = (0, -0.5, 1), d = 1.
  DepthAlignment a;
  a.depth = Intrinsics{80, 80, 31.5, 23.5, 64, 48};
  a.color = Intrinsics{100, 100, 39.5, 29.5, 80, 60};
  a.color_from_depth = translation(0.02, -0.01, 0);
  a.unit = 0.0001;
  cv::Mat raw(48, 64, CV_16U);
  for (int v = 0; v < 48; ++v)
    for (int u = 0; u < 64; ++u) {
      const double ry = (v - a.depth.cy) / a.depth.fy;
      raw.at<uint16_t>(v, u) = static_cast<uint16_t>(std::lround(1.0 / (1.0 - 0.5 * ry) / a.unit));
    }
  const cv::Mat d = align_depth_to_color(raw, a);
  const double nt = -0.5 * -0.01;  // n . t
  int checked = 0;
  for (int v = 5; v < 55; ++v)
    for (int u = 10; u < 70; ++u) {
      const float z = d.at<float>(v, u);
      if (z <= 0) continue;
      const double ry = (v - a.color.cy) / a.color.fy;
      const double expected = (1.0 + nt) / (1.0 - 0.5 * ry);
      EXPECT_NEAR(z, expected, 0.015 * expected) << u << "," << v;
      ++checked;
    }
  EXPECT_GT(checked, 50 * 60 * 9 / 10);  // a plane has no occlusion: (almost) every pixel is reached
}

TEST(DepthAlignment, InverseBrownConradySpreadsRaysOutward) {
  // One measured pixel 30 px right of the centre; k1 = 1: the ray's x is x (1 + x^2) for x = 0.3,
  // so it lands at 50 + 100 * 0.327 = 82.7 instead of the pinhole's 80 (its footprint, the corners
  // 0.295 and 0.305 so moved, covers 82.07 to 83.34: pixels 82 and 83).
  DepthAlignment a = pinhole_pair(100, 101, 21);
  a.depth_model.k1 = 1.0;
  cv::Mat raw(21, 101, CV_16U, cv::Scalar(0));
  raw.at<uint16_t>(10, 80) = 1000;
  const cv::Mat d = align_depth_to_color(raw, a);
  for (int x = 0; x < 101; ++x) EXPECT_EQ(d.at<float>(10, x) > 0, x == 82 || x == 83) << x;
}

TEST(DepthAlignment, EdgeDistanceIsSmallWhenEdgesMeetAndGrowsWithAShift) {
  cv::Mat grey(80, 100, CV_8U, cv::Scalar(40));
  grey(cv::Rect(30, 20, 40, 40)).setTo(220);
  cv::Mat depth(80, 100, CV_32F, cv::Scalar(2.0f));
  depth(cv::Rect(30, 20, 40, 40)).setTo(1.0f);
  cv::Mat de, ie;
  EXPECT_LE(depth_edge_distance(grey, depth, &de, &ie), 1.0);
  EXPECT_GT(cv::countNonZero(de), 100);
  EXPECT_GT(cv::countNonZero(ie), 100);
  cv::Mat shifted(80, 100, CV_32F, cv::Scalar(2.0f));
  shifted(cv::Rect(36, 26, 40, 40)).setTo(1.0f);
  EXPECT_GE(depth_edge_distance(grey, shifted), 4.0);
  EXPECT_TRUE(std::isnan(depth_edge_distance(grey, cv::Mat(80, 100, CV_32F, cv::Scalar(2.0f)))));
}

// ---- rank correlation and depth baselines -------------------------------------------------------

TEST(Spearman, HandComputedValues) {
  EXPECT_DOUBLE_EQ(spearman({1, 2, 3, 4}, {10, 20, 30, 45}), 1.0);
  EXPECT_DOUBLE_EQ(spearman({1, 2, 3, 4}, {4, 3, 2, 1}), -1.0);
  // ties: ranks (1, 2.5, 2.5, 4) against (1, 2, 3, 4): 4.5 / sqrt(4.5 * 5)
  EXPECT_NEAR(spearman({1, 2, 2, 3}, {1, 2, 3, 4}), 4.5 / std::sqrt(22.5), 1e-12);
  // (3, 1, 2) against (1, 2, 3): deviations (1, -1, 0) . (-1, 0, 1) = -1 over 2: -0.5
  EXPECT_NEAR(spearman({30, 10, 20}, {1, 2, 3}), -0.5, 1e-12);
  EXPECT_TRUE(std::isnan(spearman({2, 2, 2}, {1, 2, 3})));
  EXPECT_TRUE(std::isnan(spearman({1}, {1})));
}

TEST(DepthBaselines, BestConstantIsTheInverseWeightedMedian) {
  EXPECT_EQ(best_constant_depth({4, 1, 2}), 1.0);  // weights 1, 0.5, 0.25: the first already holds half
  const std::vector<double> g = {1, 1.1, 1.2, 10};  // cumulative 1, 1.909 of 2.842: 1.1
  EXPECT_EQ(best_constant_depth(g), 1.1);
  auto abs_rel = [&](double c) {
    double s = 0;
    for (double v : g) s += std::fabs(v - c) / v;
    return s / g.size();
  };
  for (double c = 0.5; c < 12; c += 0.01) EXPECT_GE(abs_rel(c) + 1e-12, abs_rel(1.1)) << c;
  EXPECT_TRUE(std::isnan(best_constant_depth({})));
}

TEST(DepthBaselines, RowPriorIsInverseDepthLinearInTheRow) {
  const std::vector<float> d = row_prior_depth(2, 4);
  ASSERT_EQ(d.size(), 8u);
  for (int y = 0; y < 4; ++y)
    for (int x = 0; x < 2; ++x) EXPECT_FLOAT_EQ(d[2 * y + x], 1.0f / (1.0f + (y + 0.5f) / 4.0f));
  EXPECT_GT(d[0], d[7]);  // lower rows are nearer
}

TEST(DepthBaselines, ScoresOnHandMadeGroundTruth) {
  DepthParams p;
  // A flat wall at 2 m: both constants are exact, the row prior is not and has no rank correlation.
  const std::vector<float> wall(6 * 4, 2.0f);
  DepthBaselineScores b = depth_baselines(wall.data(), 6, 4, p);
  ASSERT_TRUE(b.ok[kMedianConstant] && b.ok[kBestConstant] && b.ok[kRowPrior]);
  EXPECT_EQ(b.metrics[kMedianConstant].abs_rel, 0.0);
  EXPECT_EQ(b.metrics[kBestConstant].abs_rel, 0.0);
  EXPECT_GT(b.metrics[kRowPrior].abs_rel, 0.05);
  EXPECT_TRUE(std::isnan(b.row_prior_spearman));
  // A ground plane that is the row prior times 3: the prior is exact after median scaling and
  // perfectly rank-correlated; the median constant's AbsRel is mean |g - median| / g.
  std::vector<float> ground = row_prior_depth(5, 4);
  for (float& v : ground) v *= 3;
  b = depth_baselines(ground.data(), 5, 4, p);
  EXPECT_NEAR(b.metrics[kRowPrior].abs_rel, 0.0, 1e-6);
  EXPECT_NEAR(b.row_prior_spearman, 1.0, 1e-12);
  const double rows[4] = {3 / 1.125, 3 / 1.375, 3 / 1.625, 3 / 1.875};
  const double med = (rows[1] + rows[2]) / 2;
  double expected = 0;
  for (double g : rows) expected += std::fabs(g - med) / g / 4;
  EXPECT_NEAR(b.metrics[kMedianConstant].abs_rel, expected, 1e-6);
  EXPECT_LE(b.metrics[kBestConstant].abs_rel, b.metrics[kMedianConstant].abs_rel + 1e-9);
  // invalid everywhere: nothing scored
  const std::vector<float> none(20, 0.0f);
  b = depth_baselines(none.data(), 5, 4, p);
  EXPECT_FALSE(b.ok[kMedianConstant] || b.ok[kBestConstant] || b.ok[kRowPrior]);
}

// ---- motion -------------------------------------------------------------------------------------

TEST(Motion, StatsOfKnownSteps) {
  // ten rotations of 1 deg about y, then five translations of 1 cm along x at 2 m median depth
  std::vector<Mat4> steps(10, rotation_y(1.0));
  MotionStats m = motion_stats(steps, {}, &steps);
  EXPECT_EQ(m.steps, 10);
  EXPECT_NEAR(m.rot_mean_deg, 1.0, 1e-9);
  EXPECT_NEAR(m.rot_median_deg, 1.0, 1e-9);
  EXPECT_NEAR(m.acc_rot_deg, 10.0, 1e-9);
  EXPECT_NEAR(m.rot_err_mean_deg, 0.0, 1e-6);
  EXPECT_TRUE(std::isnan(m.trans_rel_mean) && std::isnan(m.acc_trans_rel));  // no depth
  std::vector<Mat4> moves(5, translation(0.01, 0, 0));
  m = motion_stats(moves, {2, 2, 1, 2, 4}, nullptr);
  EXPECT_NEAR(m.rot_mean_deg, 0.0, 1e-12);
  EXPECT_NEAR(m.trans_rel_mean, (0.005 * 3 + 0.01 + 0.0025) / 5, 1e-12);
  EXPECT_NEAR(m.trans_rel_max, 0.01, 1e-12);
  EXPECT_NEAR(m.acc_trans_rel, 0.05 / 2, 1e-12);  // 5 cm over the median depth 2
  EXPECT_TRUE(std::isnan(m.rot_err_mean_deg));
  // against a truth of 1 deg steps, standing still is 1 deg off per step
  m = motion_stats(std::vector<Mat4>(10, identity4()), {}, &steps);
  EXPECT_NEAR(m.rot_err_mean_deg, 1.0, 1e-9);
}

TEST(Motion, ConstantVelocityRepeatsThePreviousStep) {
  const std::vector<Mat4> gt_steps = {rotation_y(1), translation(0, 0, 0.1), rotation_y(3)};
  const std::vector<Mat4> cv = constant_velocity_steps(gt_steps);
  ASSERT_EQ(cv.size(), 3u);
  EXPECT_EQ(cv[0], identity4());
  EXPECT_EQ(cv[1], gt_steps[0]);
  EXPECT_EQ(cv[2], gt_steps[1]);
  const std::vector<Mat4> poses = chain_steps(gt_steps);
  ASSERT_EQ(poses.size(), 4u);
  const std::vector<Mat4> back = steps_of(poses);
  for (std::size_t i = 0; i < back.size(); ++i)
    for (int k = 0; k < 16; ++k) EXPECT_NEAR(back[i][k], gt_steps[i][k], 1e-12);
}

TEST(Motion, RigidAteChargesTheScaleTheSimilarityAbsorbs) {
  std::vector<Mat4> gt, half;
  for (int i = 0; i < 6; ++i) {
    gt.push_back(multiply4(translation(0.1 * i, 0, 0.05 * i * i), rotation_y(2.0 * i)));
    Mat4 h = gt.back();
    for (int r = 0; r < 3; ++r) h[4 * r + 3] *= 0.5;
    half.push_back(h);
  }
  OdometryMetrics m;
  ASSERT_TRUE(odometry_metrics(gt, gt, &m));
  EXPECT_NEAR(m.ate_rmse, 0.0, 1e-9);
  EXPECT_NEAR(m.ate_se3_rmse, 0.0, 1e-9);
  ASSERT_TRUE(odometry_metrics(half, gt, &m));
  EXPECT_NEAR(m.ate_rmse, 0.0, 1e-9);
  EXPECT_NEAR(m.scale, 2.0, 1e-9);
  EXPECT_GT(m.ate_se3_rmse, 0.05);
}

// ---- the classical reference --------------------------------------------------------------------

TEST(Classical, KabschRecoversARotation) {
  const Mat4 R = multiply4(rotation_y(7), Mat4{1, 0, 0, 0, 0, std::cos(0.2), -std::sin(0.2), 0, 0, std::sin(0.2),
                                               std::cos(0.2), 0, 0, 0, 0, 1});
  std::vector<cv::Vec3d> a = {{1, 0, 0.2}, {0, 1, 1}, {0.3, -0.2, 1}, {-0.5, 0.1, 2}}, b;
  for (const cv::Vec3d& v : a)
    b.push_back({R[0] * v[0] + R[1] * v[1] + R[2] * v[2], R[4] * v[0] + R[5] * v[1] + R[6] * v[2],
                 R[8] * v[0] + R[9] * v[1] + R[10] * v[2]});
  const Mat4 K = kabsch_rotation(a, b);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(K[4 * r + c], R[4 * r + c], 1e-12);
}

TEST(Classical, RotationOfAnImageWarpedByAKnownRotation) {
  // A smooth random texture seen by a camera that turns 0.5 deg about y between the frames: the
  // image moves by the homography K R K^-1, which a purely rotating camera sees exactly.
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> level(0, 255);
  cv::Mat small(60, 80, CV_8U);
  for (int y = 0; y < 60; ++y)
    for (int x = 0; x < 80; ++x) small.at<uint8_t>(y, x) = static_cast<uint8_t>(level(rng));
  cv::Mat img0;
  cv::resize(small, img0, cv::Size(640, 480), 0, 0, cv::INTER_CUBIC);
  const Intrinsics k{500, 500, 319.5, 239.5, 640, 480};
  const cv::Matx33d K(k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1);
  const Mat4 T = rotation_y(0.5);  // T_prev_cur: the current camera turned by +0.5 deg about y
  cv::Matx33d R_cur_prev;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) R_cur_prev(r, c) = T[4 * c + r];  // the inverse rotation
  const cv::Matx33d H = K * R_cur_prev * K.inv();  // previous pixel -> current pixel
  cv::Mat img1;
  cv::warpPerspective(img0, img1, cv::Mat(H), img0.size(), cv::INTER_LINEAR, cv::BORDER_REFLECT);
  ClassicalOdometry odo(k);
  EXPECT_FALSE(odo.push(img0).ok);  // the first frame has no step
  const ClassicalStep s = odo.push(img1);
  ASSERT_TRUE(s.rotation_ok);
  EXPECT_GT(s.tracks, 100);
  EXPECT_GT(s.flow_px, 500 * std::tan(0.5 * kPi / 180) - 0.1);  // 4.4 px at the centre, 6.2 at the sides
  EXPECT_LT(s.flow_px, 6.3);
  EXPECT_NEAR(rotation_angle(s.R_prev_cur) * 180 / kPi, 0.5, 0.02);
  EXPECT_GT(s.R_prev_cur[2], 0);  // the sign: +y, as T
  // the same frame again: no rotation
  const ClassicalStep still = odo.push(img1.clone());
  ASSERT_TRUE(still.rotation_ok);
  EXPECT_LT(rotation_angle(still.R_prev_cur) * 180 / kPi, 0.01);
  EXPECT_LT(still.flow_px, 0.05);
}

// ---- the loader ---------------------------------------------------------------------------------

TEST(VispLoader, RefusesUnknownSequencesAndAMissingPackage) {
  DatasetOptions o;
  o.dataset = "visp";
  o.input = temp_dir().string();
  Sequence s;
  std::string error;
  o.sequence = "nope";
  EXPECT_FALSE(load_sequence(o, &s, &error));
  EXPECT_NE(error.find("castle-simu"), std::string::npos) << error;
  o.sequence = "castel";
  EXPECT_FALSE(load_sequence(o, &s, &error));
  EXPECT_NE(error.find("visp-images-data"), std::string::npos) << error;
}

TEST(VispLoader, PackageSequencesWhenInstalled) {
  ASSERT_TRUE(fs::is_directory(kVispRoot)) << "visp-images-data is not installed (" << kVispRoot
                                           << "): scripts/setup.sh installs it";
  DatasetOptions o;
  o.dataset = "visp";
  o.input = kVispRoot;
  Sequence s;
  std::string error;
  o.sequence = "castel";
  ASSERT_TRUE(load_sequence(o, &s, &error)) << error;
  EXPECT_EQ(s.frames.size(), 30u);
  EXPECT_EQ(s.depth_format, DepthFormat::VispBin);
  EXPECT_EQ(s.intrinsics.width, 640);
  EXPECT_NEAR(s.intrinsics.fx, 615.1674804688, 1e-9);
  // depth_M_color maps the image camera into the depth camera: its inverse is used
  EXPECT_NEAR(s.alignment.color_from_depth[3], 0.0247, 1e-3);
  cv::Mat depth;
  ASSERT_TRUE(read_ground_truth_depth(s, s.frames[0].gt_depth, &depth, &error)) << error;
  double lo, hi;
  cv::minMaxLoc(depth, &lo, &hi, nullptr, nullptr, depth > 0);
  EXPECT_GT(lo, 0.1);  // an SR300 at a tabletop castle: 0.18 to 0.82 m
  EXPECT_LT(hi, 1.0);
  // The alignment's choices against the alternatives, by the edge check on frame 10: the inverse of
  // depth_M_color with the depth camera's distortion sits closest to the image's edges.
  cv::Mat raw;
  ASSERT_TRUE(read_visp_depth_bin(s.frames[10].gt_depth, &raw, &error)) << error;
  const cv::Mat grey = cv::imread(s.frames[10].image, cv::IMREAD_GRAYSCALE);
  auto edge_px = [&](const DepthAlignment& a) { return depth_edge_distance(grey, align_depth_to_color(raw, a)); };
  const double chosen = edge_px(s.alignment);
  EXPECT_LT(chosen, 3.0);  // 2.3 px measured
  DepthAlignment other = s.alignment;
  other.depth_model = InverseBrownConrady{};
  EXPECT_LT(chosen + 0.5, edge_px(other));  // pinhole depth camera: 3.7 px
  other = s.alignment;
  other.color_from_depth = identity4();
  EXPECT_LT(chosen + 1.0, edge_px(other));  // no extrinsic: 4.8 px
  other.color_from_depth = inverse_rigid(s.alignment.color_from_depth);
  EXPECT_LT(chosen + 1.0, edge_px(other));  // depth_M_color taken the other way: 6.7 px

  o.sequence = "castle-simu";
  ASSERT_TRUE(load_sequence(o, &s, &error)) << error;
  ASSERT_EQ(s.gt_poses.size(), 40u);
  EXPECT_EQ(s.frames[39].gt_pose, 39);
  ASSERT_TRUE(read_ground_truth_depth(s, s.frames[0].gt_depth, &depth, &error)) << error;
  EXPECT_LT(depth_edge_distance(cv::imread(s.frames[0].image, cv::IMREAD_GRAYSCALE), depth), 1.0);

  o.sequence = "cube";
  ASSERT_TRUE(load_sequence(o, &s, &error)) << error;
  ASSERT_EQ(s.segments.size(), 3u);
  EXPECT_TRUE(s.segments[0].still);
  EXPECT_FALSE(s.segments[1].still);
  EXPECT_EQ(s.segments[1].first, 16);
  EXPECT_EQ(s.segments[1].last, 70);
}

}  // namespace
