#include "stages.h"

namespace dvo::stages {

void linear_depth_head(ExecContext& ctx, const Model& m, const ops::Mat& tokens, Buffer depth) {
  const HParams& hp = m.hparams();
  const int p = hp.patch_size, gw = hp.grid_w(), width = hp.img_width;
  const ops::Mat logits = ops::new_mat(ctx, tokens.rows, p * p, "linear_head.logits");
  ops::linear(ctx, m.weights().linear_head, tokens, logits);
  // Un-patchify: value (py, px) of token (gy, gx) is pixel (gy*p + py, gx*p + px).
  ctx.op({logits.buf, depth}, [&] {
    const float* src = ops::ptr(ctx, logits);
    float* dst = ctx.f32(depth);
    ctx.pool().parallel_for(tokens.rows, 1, [&](int b, int e, int) {
      for (int t = b; t < e; ++t) {
        const int gy = t / gw, gx = t % gw;
        for (int py = 0; py < p; ++py) {
          const float* row = src + std::size_t(t) * p * p + std::size_t(py) * p;
          float* out = dst + std::size_t(gy * p + py) * width + std::size_t(gx) * p;
          kernels::ref::sigmoid_disparity_to_depth(row, out, std::size_t(p), hp.min_depth, hp.max_depth);
        }
      }
    });
  });
}

}  // namespace dvo::stages
