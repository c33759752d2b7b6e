// The run-time self-check (docs/EVALUATION.md): the paper's consistency terms evaluated without
// gradients after every frame. The previous frame (its grey copy and its depth, both kept in the
// arena) is warped into the current view with the current depth and T_prev_cur; the photometric
// error and the geometric inconsistency D_diff give a per-pixel confidence m_s = 1 - D_diff and a
// per-frame quality score. Kernels: kernels/reference/selfcheck.cc.
#include "stages.h"

namespace dvo::stages {

void self_check(ExecContext& ctx, const Model& m, const float intrinsics[4], bool have_prev, Buffer depth,
                Buffer pose_T, Buffer grey_cur, Buffer grey_prev, Buffer prev_depth, Buffer confidence, Buffer score) {
  namespace k = kernels::ref;
  const HParams& hp = m.hparams();
  const int w = hp.img_width, h = hp.img_height;

  // 1. The warp: per-pixel confidence and per-row sums (doubles, reduced in row order below).
  const Buffer row_stats = ctx.scratch(std::size_t(h) * k::kSelfCheckRowStats * 2, "selfcheck.row_stats");
  ctx.op({depth, pose_T, grey_cur, grey_prev, prev_depth, confidence, row_stats}, [&] {
    float* conf = ctx.f32(confidence);
    double* stats = ctx.as<double>(row_stats);
    if (!have_prev) {  // first frame of a stream: nothing to check against
      std::fill(conf, conf + std::size_t(w) * h, 0.0f);
      std::fill(stats, stats + std::size_t(h) * k::kSelfCheckRowStats, 0.0);
      return;
    }
    k::SelfCheckArgs a;
    a.depth = ctx.f32(depth);
    a.prev_depth = ctx.f32(prev_depth);
    a.grey = ctx.f32(grey_cur);
    a.prev_grey = ctx.f32(grey_prev);
    a.width = w;
    a.height = h;
    a.fx = intrinsics[0];
    a.fy = intrinsics[1];
    a.cx = intrinsics[2];
    a.cy = intrinsics[3];
    // The frame's T_prev_cur (the pose head's, refined when pose_refine is on).
    const double* T = ctx.as<double>(pose_T);
    for (int i = 0; i < 12; ++i) a.pose[i] = static_cast<float>(T[i]);
    a.confidence = conf;
    a.row_stats = stats;
    ctx.pool().parallel_for(h, 4, [&](int b, int e, int) { k::self_check_rows(a, b, e); });
  });

  // 2. The frame's score: [quality, valid_fraction, photometric, ddiff, consistent_fraction];
  // quality -1 on the first frame.
  ctx.op({row_stats, score}, [&] {
    float* s = ctx.f32(score);
    const k::SelfCheckScore r = k::self_check_reduce(ctx.as<double>(row_stats), w, h);
    s[0] = have_prev ? r.quality : -1.0f;
    s[1] = r.valid_fraction;
    s[2] = r.photometric;
    s[3] = r.ddiff;
    s[4] = r.consistent_fraction;
  });

  // 3. Keep this frame's depth for the next frame's check.
  ctx.op({depth, prev_depth}, [&] {
    const float* src = ctx.f32(depth);
    std::copy(src, src + std::size_t(w) * h, ctx.f32(prev_depth));
  });
}

}  // namespace dvo::stages
