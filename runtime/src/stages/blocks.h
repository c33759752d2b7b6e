// Transformer sub-blocks shared by the encoder and decoder stages.
#pragma once

#include "stages.h"

namespace dvo::stages {

// Block-local scratch, shared by every block of a stage (its lifetime ends with the stage).
struct BlockScratch {
  ops::Mat ln, qkv, attn, mlp, adapter;
  Buffer scores;
};
// Keys and queries both have n rows (the decoder's cross-attention reads the other frame's n tokens).
BlockScratch make_block_scratch(ExecContext& ctx, int n, int dim, int heads, int mlp_dim, int adapter_dim);

// x += proj(attn(norm(x))), RoPE on q and k when `rope` is given.
void self_attention(ExecContext& ctx, const NormW& norm, const LinearW& qkv, const LinearW& proj, float eps,
                    int heads, const ops::RopeTables* rope, const ops::Mat& x, const BlockScratch& s);

// x += fc2(gelu(fc1(norm(x)))) + s * up(relu(down(x))): the AdaptFormer branch reads x before the
// MLP's residual lands. Without adapter weights, the plain MLP sub-block.
void mlp_with_adapter(ExecContext& ctx, const NormW& norm, const LinearW& fc1, const LinearW& fc2,
                      const AdapterW& adapter, float eps, float adapter_scale, const ops::Mat& x,
                      const BlockScratch& s);

// Points hook k at x when hook k reads block `index` of the combined [encoder, decoder] list:
// x itself for the stage's last block (read after the final norm), else a copy taken now.
void capture_hooks(ExecContext& ctx, const HParams& hp, int index, int last_index, const ops::Mat& x,
                   Hooks* hooks);

}  // namespace dvo::stages
