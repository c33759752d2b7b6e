// A classical two-view motion estimate per frame pair, dvo_eval's reference for the rotation rate
// on real sequences without ground truth (docs/EVALUATION.md, "Real cameras (ViSP)"): Shi-Tomasi
// corners in the previous frame (cv::goodFeaturesToTrack), tracked into the current frame by
// pyramidal Lucas-Kanade (cv::calcOpticalFlowPyrLK) and back again (tracks whose round trip misses
// by more than 1 px are dropped), then two estimates from the same tracks:
//   essential:     cv::findEssentialMat (RANSAC, 1 px, confidence 0.999) and cv::recoverPose; the
//                  translation of an essential matrix has no length, only a direction. On steps of
//                  a pixel or two the rotation trades against the translation (their flows look
//                  alike over a narrow field of view), and on a still camera E fits noise.
//   rotation only: the rotation that best maps the previous bearing vectors K^-1 (u, v, 1) onto
//                  the current ones (Kabsch), RANSAC over pairs of tracks (inliers within 1 px),
//                  refitted on the inliers: all the flow is taken for rotation, so it is exact for
//                  a still or purely rotating camera and an upper bound on a moving one's rotation
//                  when the translation's flow is small.
#pragma once

#include <opencv2/core.hpp>

#include <vector>

#include "common/intrinsics.h"
#include "trajectory.h"

namespace dvo::tools {

struct ClassicalStep {
  bool ok = false;       // false on the first frame and with fewer than 8 tracks or no pose
  int tracks = 0;        // features tracked both ways
  int inliers = 0;       // recoverPose's inliers
  double flow_px = 0;    // median displacement of the tracked features (pixels)
  Mat4 T_prev_cur = identity4();  // essential: the rotation, and the unit translation direction
  bool rotation_ok = false;       // rotation only: false with fewer than 8 tracks
  int rotation_inliers = 0;
  Mat4 R_prev_cur = identity4();  // rotation only (no translation)
};

class ClassicalOdometry {
 public:
  // k: the frames' intrinsics at their resolution.
  explicit ClassicalOdometry(const Intrinsics& k) : k_(k) {}
  // The next frame (8-bit grey); its step from the frame before.
  ClassicalStep push(const cv::Mat& grey);

 private:
  void fit_rotation(const std::vector<cv::Point2f>& prev, const std::vector<cv::Point2f>& cur, ClassicalStep* step);

  Intrinsics k_;
  cv::Mat prev_;
  cv::RNG rng_{0x5eed};  // the rotation fit's RANSAC samples: the same frames give the same answer
};

// The rotation R minimising sum |b_i - R a_i|^2 over unit vectors (Kabsch: R = V diag(1, 1, det)
// U^T from the SVD of sum a_i b_i^T = U S V^T), row-major into the rotation block of a Mat4.
Mat4 kabsch_rotation(const std::vector<cv::Vec3d>& a, const std::vector<cv::Vec3d>& b);

}  // namespace dvo::tools
