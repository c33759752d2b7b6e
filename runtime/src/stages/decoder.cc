#include "blocks.h"

namespace dvo::stages {

void decoder_embed(ExecContext& ctx, const Model& m, const ops::Mat& enc, const ops::Mat& emb) {
  ops::linear(ctx, m.weights().decoder_embed, enc, emb);
  if (m.weights().dec_pos) ops::add_table(ctx, m.weights().dec_pos, emb);
}

void decoder(ExecContext& ctx, const Model& m, const ops::RopeTables* rope, const ops::Mat& x,
             const ops::Mat& y, Hooks* hooks) {
  const HParams& hp = m.hparams();
  const ModelWeights& w = m.weights();
  const int d = hp.dec_dim;
  const BlockScratch s = make_block_scratch(ctx, x.rows, d, hp.dec_heads, hp.dec_mlp_dim, hp.adapter_dim);
  const ops::Mat memory = ops::new_mat(ctx, y.rows, d, "dec.memory_norm");
  for (int i = 0; i < hp.dec_depth; ++i) {
    const DecoderBlockW& b = w.dec[i];
    self_attention(ctx, b.norm1, b.qkv, b.proj, hp.norm_eps, hp.dec_heads, rope, x, s);

    // Cross-attention: queries from this frame, keys and values from the other frame's
    // embedding normalised by this block's norm_y. q, k, v reuse the qkv scratch's columns.
    ops::layer_norm(ctx, b.norm_y, hp.norm_eps, y, memory);
    ops::layer_norm(ctx, b.norm2, hp.norm_eps, x, s.ln);
    const ops::Mat q = s.qkv.columns(0, d), k = s.qkv.columns(d, d), v = s.qkv.columns(2 * d, d);
    ops::linear(ctx, b.cross_q, s.ln, q);
    ops::linear(ctx, b.cross_k, memory, k);
    ops::linear(ctx, b.cross_v, memory, v);
    if (rope) {
      ops::rope(ctx, *rope, hp.dec_heads, q);
      ops::rope(ctx, *rope, hp.dec_heads, k);
    }
    ops::attention(ctx, q, k, v, s.attn, hp.dec_heads, s.scores);
    ops::linear(ctx, b.cross_proj, s.attn, x, 1.0f, /*accumulate=*/true);

    mlp_with_adapter(ctx, b.norm3, b.fc1, b.fc2, b.adapter, hp.norm_eps, hp.adapter_scale, x, s);
    if (i == hp.dec_depth - 1) ops::layer_norm(ctx, w.dec_norm, hp.norm_eps, x, x);
    capture_hooks(ctx, hp, hp.enc_depth + i, hp.enc_depth + hp.dec_depth - 1, x, hooks);
  }
}

}  // namespace dvo::stages
