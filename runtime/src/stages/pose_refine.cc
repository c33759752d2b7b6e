// Photometric pose refinement (options.pose_refine; docs/API.md): the pose head's T_prev_cur
// corrected by Gauss-Newton on the grey-level difference between this frame and the previous one
// warped through this frame's depth, coarse to fine. Not in the paper: the CPU-trained head learns
// the rotation but not the translation (docs/TRAINING.md), and direct alignment on the network's
// depth recovers it. The start is the lowest-cost of the head's pose, the identity and the previous
// frame's refined pose (constant velocity), over a three-level pyramid; a motion that explains
// hardly more pixels than standing still gives way to the identity; the frame's confidence is the
// share of its pixels the final pose explains. Kernels: kernels/reference/pose_refine.cc;
// reference: models/crocodvo/pose_refine.py.
#include "stages.h"

namespace dvo::stages {

namespace {

struct Level {
  Buffer grey, prev_grey, depth, grad_x, grad_y;
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
};

kernels::ref::PoseRefineArgs level_args(const ExecContext& ctx, const Level& l, Buffer row_stats) {
  kernels::ref::PoseRefineArgs a;
  a.grey = ctx.f32(l.grey);
  a.prev_grey = ctx.f32(l.prev_grey);
  a.prev_grad_x = ctx.f32(l.grad_x);
  a.prev_grad_y = ctx.f32(l.grad_y);
  a.depth = ctx.f32(l.depth);
  a.width = l.width;
  a.height = l.height;
  a.fx = l.fx;
  a.fy = l.fy;
  a.cx = l.cx;
  a.cy = l.cy;
  a.row_stats = ctx.as<double>(row_stats);
  return a;
}

// The level's sums at `pose`.
kernels::ref::PoseRefineSums level_sums(const ExecContext& ctx, kernels::ref::PoseRefineArgs& a, const double pose[12],
                                        bool cost_only) {
  for (int i = 0; i < 12; ++i) a.pose[i] = pose[i];
  a.cost_only = cost_only;
  const auto rows = ctx.float_ops().pose_refine_rows;
  ctx.pool().parallel_for(a.height, 4, [&](int b, int e, int) { rows(a, b, e); });
  return kernels::ref::pose_refine_reduce(a.row_stats, a.height);
}

// The candidate of lowest mean cost on the level (the first of equals; one seeing too few pixels
// never wins), copied into `pose`.
void best_start(const ExecContext& ctx, const Level& l, Buffer row_stats, const double* const* candidates, int n,
                double pose[12]) {
  kernels::ref::PoseRefineArgs a = level_args(ctx, l, row_stats);
  const double min_valid = kernels::ref::kPoseRefineMinValid * l.width * l.height;
  const double* best = candidates[0];
  double best_cost = 0;
  bool have = false;
  for (int c = 0; c < n; ++c) {
    const kernels::ref::PoseRefineSums s = level_sums(ctx, a, candidates[c], /*cost_only=*/true);
    if (s.valid < min_valid) continue;
    if (!have || s.cost / s.valid < best_cost) {
      best = candidates[c];
      best_cost = s.cost / s.valid;
      have = true;
    }
  }
  for (int i = 0; i < 12; ++i) pose[i] = best[i];
}

// At most `iterations` Gauss-Newton steps on one level from `pose`, keeping the pose of lowest
// mean cost: every step is preceded by a cost evaluation, and a step that raises it, or lowers it
// by less than kPoseRefineConverged of it, ends the level. Returns the kept pose's inlier count, -1
// when the level saw too few pixels.
double refine_level(const ExecContext& ctx, const Level& l, Buffer row_stats, int iterations, double pose[12]) {
  namespace k = kernels::ref;
  k::PoseRefineArgs a = level_args(ctx, l, row_stats);
  const double min_valid = k::kPoseRefineMinValid * l.width * l.height;
  double best[12] = {}, best_cost = 0, best_inliers = -1;
  bool have_best = false;
  for (int it = 0; it <= iterations; ++it) {
    // The last pass only decides whether its pose is kept.
    const k::PoseRefineSums s = level_sums(ctx, a, pose, /*cost_only=*/it == iterations);
    if (s.valid < min_valid) break;
    const double cost = s.cost / s.valid;
    if (have_best && cost > best_cost) break;
    const bool converged = have_best && best_cost - cost < k::kPoseRefineConverged * best_cost;
    for (int i = 0; i < 12; ++i) best[i] = pose[i];
    best_cost = cost;
    best_inliers = s.inliers;
    have_best = true;
    double step[6];
    if (converged || it == iterations || !k::pose_refine_step(s, step)) break;
    k::pose_refine_apply(step, pose);
  }
  if (have_best)
    for (int i = 0; i < 12; ++i) pose[i] = best[i];
  return best_inliers;
}

// A camera standing still: a motion must explain kPoseRefineStillMargin of the level's pixels more
// than the identity, or what it fits is noise and objects moving in front of the camera; then the
// pose and the confidence become the identity's.
void keep_still(const ExecContext& ctx, const Level& l, Buffer row_stats, double motion_inliers, double pose[12],
                float* confidence) {
  namespace k = kernels::ref;
  static const double identity[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
  k::PoseRefineArgs a = level_args(ctx, l, row_stats);
  const k::PoseRefineSums s = level_sums(ctx, a, identity, /*cost_only=*/true);
  const double pixels = double(l.width) * l.height;
  if (s.valid < k::kPoseRefineMinValid * pixels) return;
  if (s.inliers + k::kPoseRefineStillMargin * pixels < motion_inliers) return;
  for (int i = 0; i < 12; ++i) pose[i] = identity[i];
  confidence[0] = static_cast<float>(s.inliers / pixels);
}

Level coarser(const Level& l) {
  Level h;
  h.width = l.width / 2;
  h.height = l.height / 2;
  h.fx = l.fx / 2;
  h.fy = l.fy / 2;
  h.cx = (l.cx + 0.5) / 2 - 0.5;
  h.cy = (l.cy + 0.5) / 2 - 0.5;
  return h;
}

}  // namespace

void pose_refine(ExecContext& ctx, const Model& m, const float intrinsics[4], bool have_prev, Buffer grey_cur,
                 Buffer grey_prev, Buffer depth, Buffer pose_T, Buffer velocity, Buffer confidence) {
  namespace k = kernels::ref;
  const HParams& hp = m.hparams();
  // The pyramid: the model's resolution, then 2x2 averages while a level is at least 4 x 4.
  Level levels[k::kPoseRefineLevels];
  int n_levels = 1;
  Level& full = levels[0];
  full.grey = grey_cur;
  full.prev_grey = grey_prev;
  full.depth = depth;
  full.width = hp.img_width;
  full.height = hp.img_height;
  full.fx = intrinsics[0];
  full.fy = intrinsics[1];
  full.cx = intrinsics[2];
  full.cy = intrinsics[3];
  for (; n_levels < k::kPoseRefineLevels; ++n_levels) {
    const Level& fine = levels[n_levels - 1];
    if (fine.width < 4 || fine.height < 4) break;
    levels[n_levels] = coarser(fine);
  }
  // The plan keeps the names: literals.
  static const char* const kNames[k::kPoseRefineLevels][5] = {
      {"refine.grey.0", "refine.prev_grey.0", "refine.depth.0", "refine.grad_x.0", "refine.grad_y.0"},
      {"refine.grey.1", "refine.prev_grey.1", "refine.depth.1", "refine.grad_x.1", "refine.grad_y.1"},
      {"refine.grey.2", "refine.prev_grey.2", "refine.depth.2", "refine.grad_x.2", "refine.grad_y.2"}};
  static_assert(k::kPoseRefineLevels == 3, "one row of names per level");
  Buffer uses[7 + 5 * k::kPoseRefineLevels];
  std::size_t n_uses = 0;
  for (Buffer b : {grey_cur, grey_prev, depth, pose_T, velocity, confidence}) uses[n_uses++] = b;
  for (int i = 0; i < n_levels; ++i) {
    Level& l = levels[i];
    const std::size_t px = std::size_t(l.width) * l.height;
    if (i > 0) {
      l.grey = ctx.scratch(px, kNames[i][0]);
      l.prev_grey = ctx.scratch(px, kNames[i][1]);
      l.depth = ctx.scratch(px, kNames[i][2]);
      for (Buffer b : {l.grey, l.prev_grey, l.depth}) uses[n_uses++] = b;
    }
    l.grad_x = ctx.scratch(px, kNames[i][3]);
    l.grad_y = ctx.scratch(px, kNames[i][4]);
    uses[n_uses++] = l.grad_x;
    uses[n_uses++] = l.grad_y;
  }
  const Buffer row_stats = ctx.scratch(std::size_t(full.height) * k::kPoseRefineRowStats * 2, "refine.row_stats");
  uses[n_uses++] = row_stats;

  ctx.op(uses, n_uses, [&] {
    double* vel = ctx.as<double>(velocity);  // [12] T, [12] 1 when a previous refined pose exists
    float* conf = ctx.f32(confidence);
    conf[0] = -1.0f;
    if (!have_prev) {  // first frame of a stream: the identity stays, no velocity yet
      vel[12] = 0.0;
      return;
    }
    ThreadPool& pool = ctx.pool();
    for (int i = 1; i < n_levels; ++i) {
      const Level& fine = levels[i - 1];
      const Level& l = levels[i];
      pool.parallel_for(l.height, 8, [&](int b, int e, int) {
        k::downsample2x2(ctx.f32(fine.grey), fine.width, fine.height, ctx.f32(l.grey), b, e);
        k::downsample2x2(ctx.f32(fine.prev_grey), fine.width, fine.height, ctx.f32(l.prev_grey), b, e);
        k::downsample2x2(ctx.f32(fine.depth), fine.width, fine.height, ctx.f32(l.depth), b, e);
      });
    }
    for (int i = 0; i < n_levels; ++i) {
      const Level& l = levels[i];
      pool.parallel_for(l.height, 8, [&](int b, int e, int) {
        k::image_gradients(ctx.f32(l.prev_grey), l.width, l.height, ctx.f32(l.grad_x), ctx.f32(l.grad_y), b, e);
      });
    }
    double* T = ctx.as<double>(pose_T);
    // The start: the head's pose, a camera standing still, or the previous step (constant velocity).
    const double head[12] = {T[0], T[1], T[2], T[3], T[4], T[5], T[6], T[7], T[8], T[9], T[10], T[11]};
    static const double identity[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
    const double* candidates[3] = {head, identity, vel};
    best_start(ctx, levels[n_levels - 1], row_stats, candidates, vel[12] > 0 ? 3 : 2, T);
    // The confidence is the finest level's that saw enough pixels.
    double inliers = -1;
    int finest = -1;
    for (int i = n_levels - 1; i >= 0; --i) {
      const int iterations = i == 0 ? k::kPoseRefineFinestIterations : k::kPoseRefineIterations;
      const double level_inliers = refine_level(ctx, levels[i], row_stats, iterations, T);
      if (level_inliers < 0) continue;
      inliers = level_inliers;
      finest = i;
    }
    if (finest >= 0) {
      const Level& l = levels[finest];
      const double pixels = double(l.width) * l.height;
      conf[0] = static_cast<float>(inliers / pixels);
      keep_still(ctx, l, row_stats, inliers, T, conf);
    }
    for (int i = 0; i < 12; ++i) vel[i] = T[i];
    vel[12] = 1.0;
  });
}

}  // namespace dvo::stages
