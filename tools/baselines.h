// Baselines dvo_eval --baselines scores on the same frames as the model (docs/EVALUATION.md, "Real
// cameras (ViSP)"): three depth maps that look at no image, and two motions that look at no image
// either (zero motion, and the ground truth's previous step repeated).
#pragma once

#include <array>
#include <vector>

#include "metrics.h"
#include "trajectory.h"

namespace dvo::tools {

enum DepthBaseline { kMedianConstant, kBestConstant, kRowPrior, kNumDepthBaselines };
// JSON keys: "median_constant", "best_constant", "row_prior".
extern const char* const kDepthBaselineKeys[kNumDepthBaselines];
// Row labels of the markdown tables.
extern const char* const kDepthBaselineLabels[kNumDepthBaselines];

// One ground-truth map's baselines, over depth_metrics' valid pixels:
//   median_constant: any constant, median-scaled (so median(gt) everywhere), whatever p says;
//   best_constant:   the image's AbsRel-optimal constant (best_constant_depth), unscaled: an
//                    oracle that knows the ground truth, the lowest AbsRel a constant reaches;
//   row_prior:       row_prior_depth, median-scaled as p says (like the model).
// A constant has no rank correlation (NaN); the row prior's is row_prior_spearman.
struct DepthBaselineScores {
  std::array<DepthMetrics, kNumDepthBaselines> metrics{};
  std::array<bool, kNumDepthBaselines> ok{};
  double row_prior_spearman = NAN;
};
DepthBaselineScores depth_baselines(const float* gt, int width, int height, const DepthParams& p);

// Relative poses T_{i-1}^-1 T_i of a camera-to-world trajectory (n - 1 of them).
std::vector<Mat4> steps_of(const std::vector<Mat4>& poses);
// A trajectory from relative poses, starting at the identity (steps.size() + 1 poses).
std::vector<Mat4> chain_steps(const std::vector<Mat4>& steps);
// Constant velocity: every step is the ground truth's previous step (the first is the identity:
// there is none before it); as many steps as gt_steps.
std::vector<Mat4> constant_velocity_steps(const std::vector<Mat4>& gt_steps);

}  // namespace dvo::tools
