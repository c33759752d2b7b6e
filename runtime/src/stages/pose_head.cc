#include "stages.h"

namespace dvo::stages {

void pose_head(ExecContext& ctx, const Model& m, const ops::Mat& enc_prev, const ops::Mat& enc_cur,
               Buffer pose6) {
  const HParams& hp = m.hparams();
  const ModelWeights& w = m.weights();
  const int de = hp.enc_dim, hidden_dim = hp.pose_hidden_dim;
  const ops::Mat hidden = ops::new_mat(ctx, enc_cur.rows, hidden_dim, "pose.hidden");

  // fc1 on the per-patch concatenation [prev, cur] without building it: the weight's first De
  // columns multiply the previous frame's tokens, the last De the current frame's.
  LinearW prev_half = w.pose_fc1;
  prev_half.in = de;
  LinearW cur_half = prev_half;
  cur_half.w = w.pose_fc1.w + de;
  cur_half.b = nullptr;
  ctx.op({enc_prev.buf, enc_cur.buf, hidden.buf}, [&] {
    kernels::ref::GemmArgs g;
    g.lda = de;
    g.ldw = 2 * de;
    g.ldc = hidden_dim;
    g.n_cols = hidden_dim;
    g.k = de;
    g.c = ops::ptr(ctx, hidden);
    kernels::ref::GemmArgs first = g, second = g;
    first.a = ops::ptr(ctx, enc_prev);
    first.w = prev_half.w;
    first.bias = prev_half.b;
    second.a = ops::ptr(ctx, enc_cur);
    second.w = cur_half.w;
    second.accumulate = true;
    ctx.pool().parallel_for(enc_cur.rows, 1, [&](int b, int e, int) {
      kernels::ref::gemm_f32(first, b, e);
      kernels::ref::gemm_f32(second, b, e);
    });
  });
  ops::relu(ctx, hidden);

  // mean over patches commutes with the linear fc2: average the hidden rows, then apply fc2 once.
  ctx.op({hidden.buf, pose6}, [&] {
    const float* h = ops::ptr(ctx, hidden);
    float* out = ctx.f32(pose6);
    float* mean = out + 8;  // pose6 holds 8 + hidden_dim floats: raw pose, then the mean row
    for (int j = 0; j < hidden_dim; ++j) {
      double sum = 0;
      for (int r = 0; r < hidden.rows; ++r) sum += h[std::size_t(r) * hidden_dim + j];
      mean[j] = static_cast<float>(sum / hidden.rows);
    }
    kernels::ref::GemmArgs g;
    g.a = mean;
    g.lda = hidden_dim;
    g.w = w.pose_fc2.w;
    g.ldw = hidden_dim;
    g.bias = w.pose_fc2.b;
    g.c = out;
    g.ldc = 6;
    g.n_cols = 6;
    g.k = hidden_dim;
    kernels::ref::gemm_f32(g, 0, 1);
  });
}

}  // namespace dvo::stages
