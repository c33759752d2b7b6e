#include "blocks.h"

namespace dvo::stages {

BlockScratch make_block_scratch(ExecContext& ctx, int n, int dim, int heads, int mlp_dim, int adapter_dim) {
  BlockScratch s;
  s.ln = ops::new_mat(ctx, n, dim, "block.ln");
  s.qkv = ops::new_mat(ctx, n, 3 * dim, "block.qkv");
  s.attn = ops::new_mat(ctx, n, dim, "block.attn");
  s.mlp = ops::new_mat(ctx, n, mlp_dim, "block.mlp");
  if (adapter_dim > 0) s.adapter = ops::new_mat(ctx, n, adapter_dim, "block.adapter");
  s.scores = ctx.scratch(std::size_t(ctx.num_threads()) * ops::attention_scratch_floats(ctx, n, dim / heads),
                         "attention.scores");
  return s;
}

void self_attention(ExecContext& ctx, const NormW& norm, const LinearW& qkv, const LinearW& proj, float eps,
                    int heads, const ops::RopeTables* rope, const ops::Mat& x, const BlockScratch& s) {
  const int d = x.cols;
  ops::layer_norm(ctx, norm, eps, x, s.ln);
  ops::linear(ctx, qkv, s.ln, s.qkv);
  const ops::Mat q = s.qkv.columns(0, d), k = s.qkv.columns(d, d), v = s.qkv.columns(2 * d, d);
  if (rope) {
    ops::rope(ctx, *rope, heads, q);
    ops::rope(ctx, *rope, heads, k);
  }
  ops::attention(ctx, q, k, v, s.attn, heads, s.scores);
  ops::linear(ctx, proj, s.attn, x, 1.0f, /*accumulate=*/true);
}

void mlp_with_adapter(ExecContext& ctx, const NormW& norm, const LinearW& fc1, const LinearW& fc2,
                      const AdapterW& adapter, float eps, float adapter_scale, const ops::Mat& x,
                      const BlockScratch& s) {
  ops::layer_norm(ctx, norm, eps, x, s.ln);
  const bool has_adapter = adapter.down.packed.weights != nullptr;
  if (has_adapter) {
    ops::linear(ctx, adapter.down, x, s.adapter);
    ops::relu(ctx, s.adapter);
  }
  ops::linear(ctx, fc1, s.ln, s.mlp);
  ops::gelu(ctx, s.mlp);
  ops::linear(ctx, fc2, s.mlp, x, 1.0f, /*accumulate=*/true);
  if (has_adapter) ops::linear(ctx, adapter.up, s.adapter, x, adapter_scale, /*accumulate=*/true);
}

void capture_hooks(ExecContext& ctx, const HParams& hp, int index, int last_index, const ops::Mat& x,
                   Hooks* hooks) {
  if (!hooks || !hp.dpt) return;
  for (int k = 0; k < 4; ++k) {
    if (hp.dpt_hooks[k] != index) continue;
    if (index == last_index) {
      hooks->mat[k] = x;
    } else {
      hooks->mat[k] = ops::new_mat(ctx, x.rows, x.cols, "dpt.hook");
      ops::copy(ctx, x, hooks->mat[k]);
    }
    hooks->set[k] = true;
  }
}

}  // namespace dvo::stages
