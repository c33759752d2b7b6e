#include "classical.h"

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include <algorithm>
#include <cmath>
#include <vector>

namespace dvo::tools {

namespace {

constexpr int kMaxCorners = 1000;
constexpr double kCornerQuality = 0.01, kMinDistance = 7;  // pixels
constexpr double kRoundTripPx = 1.0, kRansacPx = 1.0, kConfidence = 0.999;
constexpr int kMinTracks = 8;
constexpr double kFarPoints = 1e9;  // recoverPose's distance threshold, in baselines

constexpr int kRotationIterations = 200;

// The angle between two unit vectors, radians.
double angle_between(const cv::Vec3d& a, const cv::Vec3d& b) { return std::atan2(cv::norm(a.cross(b)), a.dot(b)); }

}  // namespace

Mat4 kabsch_rotation(const std::vector<cv::Vec3d>& a, const std::vector<cv::Vec3d>& b) {
  cv::Matx33d H = cv::Matx33d::zeros();
  for (std::size_t i = 0; i < a.size(); ++i) H += a[i] * b[i].t();
  cv::Mat w, u, vt;
  cv::SVD::compute(cv::Mat(H), w, u, vt);
  const cv::Matx33d U(u), Vt(vt);
  cv::Matx33d D = cv::Matx33d::eye();
  D(2, 2) = cv::determinant(Vt.t() * U.t()) < 0 ? -1 : 1;
  const cv::Matx33d R = Vt.t() * D * U.t();
  Mat4 T = identity4();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) T[4 * r + c] = R(r, c);
  return T;
}

void ClassicalOdometry::fit_rotation(const std::vector<cv::Point2f>& p0, const std::vector<cv::Point2f>& p1,
                                     ClassicalStep* step) {
  auto bearing = [&](const cv::Point2f& p) {
    const cv::Vec3d v((p.x - k_.cx) / k_.fx, (p.y - k_.cy) / k_.fy, 1.0);
    return v / cv::norm(v);
  };
  std::vector<cv::Vec3d> a, b;
  for (std::size_t i = 0; i < p0.size(); ++i) {
    a.push_back(bearing(p0[i]));
    b.push_back(bearing(p1[i]));
  }
  const double tolerance = kRansacPx / std::max(k_.fx, k_.fy);  // radians
  auto inliers_of = [&](const Mat4& T, std::vector<int>* idx) {
    idx->clear();
    for (std::size_t i = 0; i < a.size(); ++i) {
      const cv::Vec3d r(T[0] * a[i][0] + T[1] * a[i][1] + T[2] * a[i][2], T[4] * a[i][0] + T[5] * a[i][1] + T[6] * a[i][2],
                        T[8] * a[i][0] + T[9] * a[i][1] + T[10] * a[i][2]);
      if (angle_between(r, b[i]) < tolerance) idx->push_back(static_cast<int>(i));
    }
  };
  std::vector<int> best, idx;
  const int n = static_cast<int>(a.size());
  for (int it = 0; it < kRotationIterations; ++it) {
    const int i = rng_.uniform(0, n), j = rng_.uniform(0, n);
    if (i == j) continue;
    inliers_of(kabsch_rotation({a[i], a[j]}, {b[i], b[j]}), &idx);
    if (idx.size() > best.size()) best = idx;
  }
  if (best.size() < 2) return;
  std::vector<cv::Vec3d> ai, bi;
  for (int i : best) {
    ai.push_back(a[i]);
    bi.push_back(b[i]);
  }
  // x_cur = R x_prev maps the previous camera's rays into the current one: T_cur_prev.
  step->R_prev_cur = inverse_rigid(kabsch_rotation(ai, bi));
  inliers_of(inverse_rigid(step->R_prev_cur), &idx);
  step->rotation_inliers = static_cast<int>(idx.size());
  step->rotation_ok = true;
}

ClassicalStep ClassicalOdometry::push(const cv::Mat& grey) {
  CV_Assert(grey.type() == CV_8U);
  ClassicalStep step;
  if (prev_.empty()) {
    prev_ = grey.clone();
    return step;
  }
  std::vector<cv::Point2f> p0, p1, back;
  cv::goodFeaturesToTrack(prev_, p0, kMaxCorners, kCornerQuality, kMinDistance);
  std::vector<uchar> ok1, ok2;
  std::vector<float> err;
  if (!p0.empty()) {
    cv::calcOpticalFlowPyrLK(prev_, grey, p0, p1, ok1, err);
    cv::calcOpticalFlowPyrLK(grey, prev_, p1, back, ok2, err);
  }
  std::vector<cv::Point2f> a, b;
  std::vector<double> flow;
  for (std::size_t i = 0; i < p0.size(); ++i) {
    if (!ok1[i] || !ok2[i] || cv::norm(back[i] - p0[i]) > kRoundTripPx) continue;
    a.push_back(p0[i]);
    b.push_back(p1[i]);
    flow.push_back(cv::norm(p1[i] - p0[i]));
  }
  prev_ = grey.clone();
  step.tracks = static_cast<int>(a.size());
  if (!flow.empty()) {
    std::nth_element(flow.begin(), flow.begin() + flow.size() / 2, flow.end());
    step.flow_px = flow[flow.size() / 2];
  }
  if (step.tracks < kMinTracks) return step;
  fit_rotation(a, b, &step);
  const cv::Matx33d K(k_.fx, 0, k_.cx, 0, k_.fy, k_.cy, 0, 0, 1);
  cv::Mat mask;
  cv::Mat E = cv::findEssentialMat(a, b, K, cv::RANSAC, kConfidence, kRansacPx, mask);
  if (E.rows < 3 || E.cols != 3) return step;
  E = E.rowRange(0, 3).clone();  // a 3k x 3 stack holds k solutions: the first
  cv::Mat R, t;
  // The overload with a distance threshold: the default one drops points farther than 50 baselines
  // as "at infinity", which on small steps (a pixel or two of flow) is every point.
  cv::Mat points;
  step.inliers = cv::recoverPose(E, a, b, K, R, t, kFarPoints, mask, points);
  if (step.inliers <= 0) return step;
  // recoverPose: x_cur = R x_prev + t, i.e. T_cur_prev; the step is its inverse.
  Mat4 T = identity4();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) T[4 * r + c] = R.at<double>(r, c);
    T[4 * r + 3] = t.at<double>(r);
  }
  step.T_prev_cur = inverse_rigid(T);
  step.ok = true;
  return step;
}

}  // namespace dvo::tools
