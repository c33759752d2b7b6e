// Photometric pose refinement (options.pose_refine; docs/API.md): the pose head's T_prev_cur
// corrected by Gauss-Newton on the grey-level difference between this frame and the previous one
// warped through this frame's depth, coarse to fine. Not in the paper: the CPU-trained head learns
// the rotation but not the translation (docs/TRAINING.md), and direct alignment on the network's
// depth recovers it. Kernels: kernels/reference/pose_refine.cc; reference:
// models/crocodvo/pose_refine.py.
#include "stages.h"

namespace dvo::stages {

namespace {

struct Level {
  Buffer grey, prev_grey, depth, grad_x, grad_y;
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
};

// Gauss-Newton on one level from `pose`, keeping the pose of lowest mean cost: every step is
// preceded by a cost evaluation and a step that raises it ends the level.
void refine_level(ExecContext& ctx, const Level& l, Buffer row_stats, double pose[12]) {
  namespace k = kernels::ref;
  k::PoseRefineArgs a;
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
  const double min_valid = k::kPoseRefineMinValid * l.width * l.height;
  double best[12], best_cost = 0;
  bool have_best = false;
  const auto rows = ctx.float_ops().pose_refine_rows;
  for (int it = 0; it <= k::kPoseRefineIterations; ++it) {
    for (int i = 0; i < 12; ++i) a.pose[i] = pose[i];
    a.cost_only = it == k::kPoseRefineIterations;  // the last pass only decides whether its pose is kept
    ctx.pool().parallel_for(l.height, 4, [&](int b, int e, int) { rows(a, b, e); });
    const k::PoseRefineSums s = k::pose_refine_reduce(a.row_stats, l.height);
    if (s.valid < min_valid) break;
    const double cost = s.cost / s.valid;
    if (have_best && cost > best_cost) break;
    for (int i = 0; i < 12; ++i) best[i] = pose[i];
    best_cost = cost;
    have_best = true;
    double step[6];
    if (it == k::kPoseRefineIterations || !k::pose_refine_step(s, step)) break;
    k::pose_refine_apply(step, pose);
  }
  if (have_best)
    for (int i = 0; i < 12; ++i) pose[i] = best[i];
}

}  // namespace

void pose_refine(ExecContext& ctx, const Model& m, const float intrinsics[4], bool have_prev, Buffer grey_cur,
                 Buffer grey_prev, Buffer depth, Buffer pose_T) {
  namespace k = kernels::ref;
  static_assert(k::kPoseRefineLevels == 2, "the pyramid below has two levels");
  const HParams& hp = m.hparams();
  Level full;
  full.grey = grey_cur;
  full.prev_grey = grey_prev;
  full.depth = depth;
  full.width = hp.img_width;
  full.height = hp.img_height;
  full.fx = intrinsics[0];
  full.fy = intrinsics[1];
  full.cx = intrinsics[2];
  full.cy = intrinsics[3];
  Level half;
  half.width = full.width / 2;
  half.height = full.height / 2;
  half.fx = full.fx / 2;
  half.fy = full.fy / 2;
  half.cx = (full.cx + 0.5) / 2 - 0.5;
  half.cy = (full.cy + 0.5) / 2 - 0.5;
  const std::size_t full_px = std::size_t(full.width) * full.height, half_px = std::size_t(half.width) * half.height;
  full.grad_x = ctx.scratch(full_px, "refine.grad_x.0");
  full.grad_y = ctx.scratch(full_px, "refine.grad_y.0");
  half.grey = ctx.scratch(half_px, "refine.grey.1");
  half.prev_grey = ctx.scratch(half_px, "refine.prev_grey.1");
  half.depth = ctx.scratch(half_px, "refine.depth.1");
  half.grad_x = ctx.scratch(half_px, "refine.grad_x.1");
  half.grad_y = ctx.scratch(half_px, "refine.grad_y.1");
  const Buffer row_stats = ctx.scratch(std::size_t(full.height) * k::kPoseRefineRowStats * 2, "refine.row_stats");

  ctx.op({grey_cur, grey_prev, depth, pose_T, full.grad_x, full.grad_y, half.grey, half.prev_grey, half.depth,
          half.grad_x, half.grad_y, row_stats},
         [&] {
           if (!have_prev) return;  // first frame of a stream: the identity stays
           ThreadPool& pool = ctx.pool();
           pool.parallel_for(half.height, 8, [&](int b, int e, int) {
             k::downsample2x2(ctx.f32(grey_cur), full.width, full.height, ctx.f32(half.grey), b, e);
             k::downsample2x2(ctx.f32(grey_prev), full.width, full.height, ctx.f32(half.prev_grey), b, e);
             k::downsample2x2(ctx.f32(depth), full.width, full.height, ctx.f32(half.depth), b, e);
           });
           for (const Level* l : {&half, &full})
             pool.parallel_for(l->height, 8, [&](int b, int e, int) {
               k::image_gradients(ctx.f32(l->prev_grey), l->width, l->height, ctx.f32(l->grad_x), ctx.f32(l->grad_y),
                                  b, e);
             });
           double* T = ctx.as<double>(pose_T);
           if (half.width >= 2 && half.height >= 2) refine_level(ctx, half, row_stats, T);
           refine_level(ctx, full, row_stats, T);
         });
}

}  // namespace dvo::stages
