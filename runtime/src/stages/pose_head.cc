#include "stages.h"

namespace dvo::stages {

void pose_head(ExecContext& ctx, const Model& m, const ops::Mat& enc_prev, const ops::Mat& enc_cur,
               Buffer pose6) {
  const HParams& hp = m.hparams();
  const ModelWeights& w = m.weights();
  const int de = hp.enc_dim, n = enc_cur.rows;

  // The patch-wise concatenation [prev, cur] (the previous frame's tokens first).
  const ops::Mat pair = ops::new_mat(ctx, n, 2 * de, "pose.pair");
  ops::copy(ctx, enc_prev, pair.columns(0, de));
  ops::copy(ctx, enc_cur, pair.columns(de, de));
  const ops::Mat hidden = ops::new_mat(ctx, n, hp.pose_hidden_dim, "pose.hidden");
  ops::linear(ctx, w.pose_fc1, pair, hidden);
  ops::relu(ctx, hidden);

  // mean over patches commutes with the linear fc2: average the hidden rows, then apply fc2 once.
  // pose6 holds 8 floats of raw pose, then the mean row.
  const ops::Mat mean{pose6, 1, hp.pose_hidden_dim, hp.pose_hidden_dim, 8};
  ctx.op({hidden.buf, pose6}, [&] {
    const float* h = ops::ptr(ctx, hidden);
    float* avg = ops::ptr(ctx, mean);
    for (int j = 0; j < hp.pose_hidden_dim; ++j) {
      double sum = 0;
      for (int r = 0; r < n; ++r) sum += h[std::size_t(r) * hp.pose_hidden_dim + j];
      avg[j] = static_cast<float>(sum / n);
    }
  });
  ops::linear(ctx, w.pose_fc2, mean, ops::Mat{pose6, 1, 6, 6, 0});
}

}  // namespace dvo::stages
