#include "blocks.h"

namespace dvo::stages {

void encoder(ExecContext& ctx, const Model& m, const ops::RopeTables* rope, const ops::Mat& patches,
             const ops::Mat& x, Hooks* hooks) {
  const HParams& hp = m.hparams();
  const ModelWeights& w = m.weights();
  ops::linear(ctx, w.patch_embed, patches, x);
  if (w.enc_pos) ops::add_table(ctx, w.enc_pos, x);

  const BlockScratch s = make_block_scratch(ctx, x.rows, hp.enc_dim, hp.enc_heads, hp.enc_mlp_dim, hp.adapter_dim);
  for (int i = 0; i < hp.enc_depth; ++i) {
    const EncoderBlockW& b = w.enc[i];
    self_attention(ctx, b.norm1, b.qkv, b.proj, hp.norm_eps, hp.enc_heads, rope, x, s);
    mlp_with_adapter(ctx, b.norm2, b.fc1, b.fc2, b.adapter, hp.norm_eps, hp.adapter_scale, x, s);
    if (i == hp.enc_depth - 1) ops::layer_norm(ctx, w.enc_norm, hp.norm_eps, x, x);
    capture_hooks(ctx, hp, i, hp.enc_depth - 1, x, hooks);
  }
}

}  // namespace dvo::stages
