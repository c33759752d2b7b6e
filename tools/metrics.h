// Evaluation metrics of dvo_eval (docs/EVALUATION.md); tests/python/eval_reference.py is the
// independent implementation they are cross-checked against.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "trajectory.h"
#include "umeyama.h"

namespace dvo::tools {

// The median (the mean of the two middle values for an even count); NaN when empty.
double median_value(std::vector<double> v);

// ---- depth ------------------------------------------------------------------------------------

// The standard evaluation crops, as pixel boxes [y0, y1) x [x0, x1) of a w x h ground truth:
//   garg:  Garg et al. (Monodepth2's KITTI Eigen crop): rows [0.40810811 h, 0.99189189 h),
//          cols [0.03594771 w, 0.96405229 w) (each bound truncated to an integer)
//   eigen: Eigen et al.'s KITTI crop: rows [0.3324324 h, 0.91351351 h), cols [0.0359477 w,
//          0.96405229 w)
//   nyu:   the NYUv2 Eigen crop, rows [45, 471) and cols [41, 601) of 640 x 480, scaled by integer
//          arithmetic (45 h / 480 ...) for other sizes
//   none:  the whole image
enum class Crop { None, Garg, Eigen, Nyu };
bool parse_crop(const std::string& name, Crop* out);
const char* crop_name(Crop c);
struct Box {
  int y0 = 0, y1 = 0, x0 = 0, x1 = 0;
};
Box crop_box(Crop c, int width, int height);

struct DepthParams {
  double min_depth = 1e-3, max_depth = 10.0;
  Crop crop = Crop::None;
  bool median_scaling = true;
};

struct DepthMetrics {
  double abs_rel = 0, sq_rel = 0, rmse = 0, rmse_log = 0, a1 = 0, a2 = 0, a3 = 0;
};
constexpr int kNumDepthMetrics = 7;
extern const char* const kDepthMetricNames[kNumDepthMetrics];  // "abs_rel", ... (the JSON keys)
double depth_metric(const DepthMetrics& m, int k);

// One image (pred and gt w x h, row-major, metres; gt 0 = invalid). Valid pixels: inside the crop,
// min_depth < gt < max_depth, pred finite and > 0. With median scaling the prediction is multiplied
// by s = median(gt) / median(pred) over the valid pixels (the mean of the two middle values for an
// even count); then clamped to [min_depth, max_depth]. Metrics over the valid pixels, in double:
// AbsRel = mean |g - p| / g, SqRel = mean (g - p)^2 / g, RMSE = sqrt(mean (g - p)^2), RMSE log =
// sqrt(mean (ln g - ln p)^2), delta_k = share with max(g / p, p / g) < 1.25^k. False when no pixel
// is valid (the image is skipped).
bool depth_metrics(const float* pred, const float* gt, int width, int height, const DepthParams& p,
                   DepthMetrics* out, double* scale, long* valid_pixels);
// Per-image metrics averaged over images (Monodepth2's convention).
DepthMetrics mean_depth_metrics(const std::vector<DepthMetrics>& per_image);
// The valid pixels of depth_metrics (crop, caps, finite positive prediction): ground truth *g and
// prediction *q, in row-major order.
void valid_depth_pairs(const float* pred, const float* gt, int width, int height, const DepthParams& p,
                       std::vector<double>* g, std::vector<double>* q);

// Spearman's rank correlation: the Pearson correlation of the average ranks (ties share the mean
// of their ranks). NaN for fewer than two pairs or a constant sample.
double spearman(const std::vector<double>& a, const std::vector<double>& b);
// Spearman between the prediction and the ground truth over depth_metrics' valid pixels (scale
// free: median scaling does not change it).
double depth_spearman(const float* pred, const float* gt, int width, int height, const DepthParams& p);

// Depth baselines (docs/EVALUATION.md, "Real cameras (ViSP)").
// The per-image AbsRel-optimal constant: the 1/g-weighted median of the ground truth g (the first
// sorted value whose cumulative weight reaches half the total; models/crocodvo/eval_metrics.py,
// best_constant_abs_rel). NaN for no values.
double best_constant_depth(std::vector<double> g);
// "Lower rows are nearer": inverse depth linear in the row, 1 / d = 1 + (y + 0.5) / h, w x h
// row-major (any scale: it is median-scaled).
std::vector<float> row_prior_depth(int width, int height);

// ---- odometry ---------------------------------------------------------------------------------

// est and gt: camera-to-world poses of the same frames, in order (associated). Both are first
// re-anchored at their first frame (world = the first camera: x right, y down, z forward). Then
//   ATE: the estimated positions aligned to the ground truth by the Sim(3) Umeyama fit (scale
//        too: monocular translation has no scale); RMSE (and mean, median) of the position errors.
//   RPE (TUM benchmark, delta = 1 frame): E_i = (G_i^-1 G_i+1)^-1 (P_i^-1 P_i+1) with P the
//        estimate with its translation scaled by the ATE scale; translation error |t(E_i)| (m),
//        rotation error angle(R(E_i)) (deg, atan2(|axis|, (tr - 1) / 2)); RMSE and mean.
//   Ground plane (the paper's): both anchored trajectories start at the identity, so they share
//        the first camera's frame; the estimate's translation is scaled by the least-squares
//        scale s_g = sum <p_gt, p_est> / sum |p_est|^2 (no rotation or offset fitted), and both are
//        projected on the first camera's x-z plane (y is down, so x-z is the ground for a level
//        camera): mean |(x, z) error| (m), and mean |yaw error| (deg), yaw = the heading of the
//        camera's forward axis in that plane, atan2(R02, R22), the error wrapped to [-180, 180).
struct OdometryMetrics {
  int poses = 0, pairs = 0;
  double scale = 0;
  double ate_rmse = 0, ate_mean = 0, ate_median = 0;
  double rpe_trans_rmse = 0, rpe_trans_mean = 0, rpe_rot_rmse_deg = 0, rpe_rot_mean_deg = 0;
  double ground_scale = 0, ground_trans_mean = 0, ground_rot_mean_deg = 0;
  double ate_se3_rmse = 0;  // the ATE after a rigid (SE(3), s = 1) Umeyama fit instead
  Sim3 alignment;
  std::vector<Mat4> est_aligned;  // Sim(3)-aligned (ATE)
  std::vector<Mat4> est_ground;   // anchored, scaled by ground_scale (ground plane, the top view)
  std::vector<Mat4> gt_anchored;
};
bool odometry_metrics(const std::vector<Mat4>& est, const std::vector<Mat4>& gt, OdometryMetrics* out);

// Rotation angle of the rotation block of a rigid transform, radians.
double rotation_angle(const Mat4& t);

// ---- motion over a segment of known motion (docs/EVALUATION.md, "Real cameras (ViSP)") -----------

// steps: the relative poses T_prev_cur of consecutive frames. depth: per step the current frame's
// median predicted depth (or empty: no translation figures, e.g. a unit-length essential-matrix
// translation). gt_steps: the ground truth's steps, or null.
//   per step: rotation angle (deg); |t| / depth (the translation in units of the scene's depth,
//             free of the monocular scale)
//   accumulated: the chained steps' rotation angle (deg) and |t| / median(depth)
//   rot_err_mean_deg: mean angle of G_i^-1 T_i (NaN without ground truth)
struct MotionStats {
  int steps = 0;
  double rot_mean_deg = NAN, rot_median_deg = NAN, rot_max_deg = NAN;
  double trans_rel_mean = NAN, trans_rel_max = NAN;
  double acc_rot_deg = NAN, acc_trans_rel = NAN;
  double rot_err_mean_deg = NAN;
};
MotionStats motion_stats(const std::vector<Mat4>& steps, const std::vector<double>& depth,
                         const std::vector<Mat4>* gt_steps);

}  // namespace dvo::tools
