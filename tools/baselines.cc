#include "baselines.h"

namespace dvo::tools {

const char* const kDepthBaselineKeys[kNumDepthBaselines] = {"median_constant", "best_constant", "row_prior"};
const char* const kDepthBaselineLabels[kNumDepthBaselines] = {
    "constant, median-scaled", "constant, AbsRel-optimal per image (oracle)", "row prior 1/d = 1 + (y + 0.5)/h"};

DepthBaselineScores depth_baselines(const float* gt, int w, int h, const DepthParams& p) {
  DepthBaselineScores b;
  const std::size_t n = std::size_t(w) * h;
  double scale;
  long valid;
  const std::vector<float> ones(n, 1.0f);
  DepthParams scaled = p, unscaled = p;
  scaled.median_scaling = true;
  unscaled.median_scaling = false;
  b.ok[kMedianConstant] = depth_metrics(ones.data(), gt, w, h, scaled, &b.metrics[kMedianConstant], &scale, &valid);
  std::vector<double> g, q;
  valid_depth_pairs(ones.data(), gt, w, h, p, &g, &q);
  if (!g.empty()) {
    const std::vector<float> best(n, static_cast<float>(best_constant_depth(g)));
    b.ok[kBestConstant] = depth_metrics(best.data(), gt, w, h, unscaled, &b.metrics[kBestConstant], &scale, &valid);
  }
  const std::vector<float> row = row_prior_depth(w, h);
  b.ok[kRowPrior] = depth_metrics(row.data(), gt, w, h, p, &b.metrics[kRowPrior], &scale, &valid);
  b.row_prior_spearman = depth_spearman(row.data(), gt, w, h, p);
  return b;
}

std::vector<Mat4> steps_of(const std::vector<Mat4>& poses) {
  std::vector<Mat4> s;
  for (std::size_t i = 1; i < poses.size(); ++i) s.push_back(multiply4(inverse_rigid(poses[i - 1]), poses[i]));
  return s;
}

std::vector<Mat4> chain_steps(const std::vector<Mat4>& steps) {
  std::vector<Mat4> p = {identity4()};
  for (const Mat4& s : steps) p.push_back(multiply4(p.back(), s));
  return p;
}

std::vector<Mat4> constant_velocity_steps(const std::vector<Mat4>& gt_steps) {
  std::vector<Mat4> s;
  for (std::size_t i = 0; i < gt_steps.size(); ++i) s.push_back(i == 0 ? identity4() : gt_steps[i - 1]);
  return s;
}

}  // namespace dvo::tools
