// The DPT depth head on NHWC maps (grid gh x gw):
//   hook k --1x1--> L_k channels --(convT k4s4 | convT k2s2 | - | conv3x3 s2)--> 4x, 2x, 1x, 1/2x
//   --layer_rn 3x3--> F channels --refinenet4..1 (x2 each)--> 8x --head (conv, x2, conv, relu, 1x1)--> 16x
#include "stages.h"

namespace dvo::stages {
namespace {

using ops::Map;

bool is_int8(const ConvW& c) { return c.packed.type == kernels::WeightType::kS8; }

// relu -> conv1 -> relu -> conv2, plus the unit's input. The ReLU after conv1 is its epilogue's;
// an int8 conv1 also reads relu(x) itself (folded into its input's quantisation), a float one
// needs a ReLU'd copy. Returns the output map.
Map residual_unit(ExecContext& ctx, const ResidualUnitW& u, const Map& x) {
  const Map mid = ops::new_map(ctx, x.h, x.w, x.c, "dpt.rcu.mid");
  const Map out = ops::new_map(ctx, x.h, x.w, x.c, "dpt.rcu.out");
  ops::ConvFusion first;
  first.relu_out = true;
  if (is_int8(u.conv1)) {
    first.relu_in = true;
    ops::conv2d(ctx, u.conv1, x, mid, 1, 1, nullptr, first);
  } else {
    ops::relu_copy(ctx, x, out);  // out's buffer as the ReLU'd copy until conv2 writes it
    ops::conv2d(ctx, u.conv1, out, mid, 1, 1, nullptr, first);
  }
  // mid is ReLU'd: an int8 conv2 quantises it as a non-negative map (relu_in is then exact).
  ops::ConvFusion second;
  second.relu_in = is_int8(u.conv2);
  ops::conv2d(ctx, u.conv2, mid, out, 1, 1, &x, second);
  return out;
}

// out = out_conv(up2x(unit2(path + unit1(skip)))) cropped to out_h x out_w (skip optional).
Map fusion(ExecContext& ctx, const FusionW& f, const Map& path, const Map* skip, int out_h, int out_w) {
  Map sum = path;
  if (skip) {
    sum = residual_unit(ctx, f.unit1, *skip);
    ops::add(ctx, ops::as_mat(path), ops::as_mat(sum));
  }
  const Map refined = residual_unit(ctx, f.unit2, sum);
  const Map up = ops::new_map(ctx, 2 * refined.h, 2 * refined.w, refined.c, "dpt.fusion.up");
  ops::resize_bilinear(ctx, refined, up, /*align_corners=*/true);
  const Map out = ops::new_map(ctx, out_h, out_w, f.out_conv.out, "dpt.fusion.out");
  ops::conv1x1_window(ctx, f.out_conv, up, out);
  return out;
}

}  // namespace

void dpt_depth_head(ExecContext& ctx, const Model& m, const Hooks& hooks, Buffer depth) {
  const HParams& hp = m.hparams();
  const DptW& w = m.weights().dpt;
  const int gh = hp.grid_h(), gw = hp.grid_w();
  namespace k = kernels::ref;

  // Reassemble: each hook to its scale.
  Map layer[4];
  for (int i = 0; i < 4; ++i) {
    const Map tokens = ops::as_map(hooks.mat[i], gh, gw);
    const Map proj = ops::new_map(ctx, gh, gw, hp.dpt_layer_dims[i], "dpt.act.proj");
    ops::conv1x1_window(ctx, w.act_proj[i], tokens, proj);
    if (i == 0 || i == 1) {
      const int kernel = w.act_up[i].kernel;
      const Map up = ops::new_map(ctx, k::conv_transpose2d_out_size(gh, kernel, kernel),
                                  k::conv_transpose2d_out_size(gw, kernel, kernel), proj.c, "dpt.act.up");
      ops::conv_transpose2d(ctx, w.act_up[i], proj, up);
      layer[i] = up;
    } else if (i == 3) {
      const Map down = ops::new_map(ctx, k::conv2d_out_size(gh, 3, 2, 1), k::conv2d_out_size(gw, 3, 2, 1),
                                    proj.c, "dpt.act.down");
      ops::conv2d(ctx, w.act_down, proj, down, 2, 1);
      layer[i] = down;
    } else {
      layer[i] = proj;
    }
  }
  Map rn[4];
  for (int i = 0; i < 4; ++i) {
    rn[i] = ops::new_map(ctx, layer[i].h, layer[i].w, hp.dpt_feature_dim, "dpt.layer_rn");
    ops::conv2d(ctx, w.layer_rn[i], layer[i], rn[i], 1, 1);
  }

  // Fuse, coarse to fine; refinenet4's output is cropped to layer 3's size (odd grids).
  Map path = fusion(ctx, w.refine[3], rn[3], nullptr, rn[2].h, rn[2].w);
  for (int i = 2; i >= 0; --i) path = fusion(ctx, w.refine[i], path, &rn[i], 2 * rn[i].h, 2 * rn[i].w);

  const Map h0 = ops::new_map(ctx, path.h, path.w, w.head0.out_c, "dpt.head0");
  ops::conv2d(ctx, w.head0, path, h0, 1, 1);
  const Map h1 = ops::new_map(ctx, 2 * path.h, 2 * path.w, h0.c, "dpt.head1");
  ops::resize_bilinear(ctx, h0, h1, /*align_corners=*/true);
  const Map h2 = ops::new_map(ctx, h1.h, h1.w, w.head2.out_c, "dpt.head2");
  ops::ConvFusion relu_after;
  relu_after.relu_out = true;
  ops::conv2d(ctx, w.head2, h1, h2, 1, 1, nullptr, relu_after);
  const Map logits = ops::new_map(ctx, h2.h, h2.w, 1, "dpt.logits");
  ops::conv1x1_window(ctx, w.head4, h2, logits);
  ctx.op({logits.buf, depth}, [&] {
    k::sigmoid_disparity_to_depth(ctx.f32(logits.buf), ctx.f32(depth), logits.floats(), hp.min_depth,
                                  hp.max_depth);
  });
}

}  // namespace dvo::stages
