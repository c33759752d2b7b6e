// The FLOP count of flops.h. Notation: grid gh x gw, N = gh * gw tokens, patch p, P = 3 p^2 values
// per patch; De, Dd encoder / decoder widths, Me, Md MLP widths, A adapter bottleneck (0: none).
// A GEMM [m x k] . [k x n] costs 2 m k n; a convolution with a k x k kernel, cin -> cout, writing an
// h x w map costs 2 h w k^2 cin cout (zero-padded taps included, as every framework counts them).
//
// Encoder block (width D, MLP M):
//   qkv 2 N D 3D + proj 2 N D D                      = 8 N D^2
//   q k^T over all heads 2 N N D + softmax . v 2 N N D = 4 N^2 D   (head_dim * heads = D)
//   MLP fc1 + fc2 2 N D M * 2                         = 4 N D M
//   adapter down + up 2 N D A * 2                     = 4 N D A
// Decoder block (width D): self-attention as above (8 N D^2 + 4 N^2 D), cross-attention:
//   projq, projk, projv (over the N memory tokens), proj  = 8 N D^2, q k^T + . v = 4 N^2 D,
//   MLP 4 N D M, adapter 4 N D A. The memory's K/V projections are recomputed every frame (only
//   the tokens E and the embeddings Y are cached), so they are counted.
// patch_embed: a stride-p Conv2d p x p is a GEMM [N x P] . [P x De]: 2 N P De.
// decoder_embed: 2 N De Dd per frame embedded (the stream embeds the new frame only).
// Linear depth head: 2 N Dd p^2. Pose head: fc1 2 N (2 De) H + fc2 2 N H 6.
// DPT head (feature width F, layer dims L0..L3, last width Ld, hook widths C_i; sizes by level:
//   level 1 = 4gh x 4gw, level 2 = 2gh x 2gw, level 3 = gh x gw, level 4 = ceil(gh/2) x ceil(gw/2)):
//   act_postprocess i: 1x1 C_i -> L_i at gh x gw; then i=0 ConvTranspose k4 s4 (k = s: each output
//     pixel takes exactly one tap, 2 (4gh)(4gw) L0^2), i=1 ConvTranspose k2 s2 (2 (2gh)(2gw) L1^2),
//     i=3 conv 3x3 s2 p1 L3 -> L3 at level 4's size;
//   layer{k}_rn: 3x3 L_k -> F at level k;
//   refinenet4: resConfUnit2 (two 3x3 F -> F) at level 4, out_conv 1x1 F -> F at gh x gw (the runtime
//     computes it on the crop window only; PyTorch on 2 ceil(gh/2) x 2 ceil(gw/2) before cropping:
//     the same for even grids);
//   refinenet3..1: resConfUnit1 + resConfUnit2 (four 3x3 F -> F) at level k, out_conv 1x1 at 2x level k;
//   head: 3x3 F -> F/2 at 8gh x 8gw, 3x3 F/2 -> Ld at 16gh x 16gw, 1x1 Ld -> 1 at 16gh x 16gw.
#include "flops.h"

namespace dvo_bench {
namespace {

double gemm(double m, double k, double n) { return 2.0 * m * k * n; }
double conv(double h, double w, double kernel, double cin, double cout) {
  return 2.0 * h * w * kernel * kernel * cin * cout;
}

double encoder_block(double n, double d, double mlp, double adapter) {
  return 8.0 * n * d * d + 4.0 * n * n * d + 4.0 * n * d * mlp + 4.0 * n * d * adapter;
}

double decoder_block(double n, double d, double mlp, double adapter) {
  const double self_attn = 8.0 * n * d * d + 4.0 * n * n * d;
  const double cross_attn = 8.0 * n * d * d + 4.0 * n * n * d;
  return self_attn + cross_attn + 4.0 * n * d * mlp + 4.0 * n * d * adapter;
}

double dpt_head(const dvo_model_info& m) {
  const double gh = m.height / m.patch_size, gw = m.width / m.patch_size;
  const double h4 = (m.height / m.patch_size + 1) / 2, w4 = (m.width / m.patch_size + 1) / 2;
  const double f = m.dpt_feature_dim, last = m.dpt_last_dim, half = m.dpt_feature_dim / 2;
  double l[4], c[4];  // layer dims, hook widths
  for (int k = 0; k < 4; ++k) {
    l[k] = m.dpt_layer_dims[k];
    c[k] = m.dpt_hooks[k] < m.enc_depth ? m.enc_dim : m.dec_dim;
  }

  // Level sizes (h, w) for levels 1..4.
  const double lh[4] = {4 * gh, 2 * gh, gh, h4}, lw[4] = {4 * gw, 2 * gw, gw, w4};

  double total = 0;
  // act_postprocess: 1x1 projections at the token grid, then the resampling convs.
  for (int k = 0; k < 4; ++k) total += conv(gh, gw, 1, c[k], l[k]);
  total += 2.0 * (4 * gh) * (4 * gw) * l[0] * l[0];  // ConvTranspose k4 s4
  total += 2.0 * (2 * gh) * (2 * gw) * l[1] * l[1];  // ConvTranspose k2 s2
  total += conv(h4, w4, 3, l[3], l[3]);              // 3x3 s2 p1
  // scratch.layer{k}_rn
  for (int k = 0; k < 4; ++k) total += conv(lh[k], lw[k], 3, l[k], f);
  // refinenet4: one residual unit at level 4, out_conv on the crop window (gh x gw).
  total += 2 * conv(h4, w4, 3, f, f) + conv(gh, gw, 1, f, f);
  // refinenet3, 2, 1: two residual units at level k, out_conv at twice level k's size.
  for (int k = 2; k >= 0; --k) total += 4 * conv(lh[k], lw[k], 3, f, f) + conv(2 * lh[k], 2 * lw[k], 1, f, f);
  // head
  total += conv(8 * gh, 8 * gw, 3, f, half) + conv(16 * gh, 16 * gw, 3, half, last) +
           conv(16 * gh, 16 * gw, 1, last, 1);
  return total;
}

}  // namespace

bool model_uses_decoder(const dvo_model_info& m) {
  if (!m.dpt) return true;
  for (int k = 0; k < 4; ++k)
    if (m.dpt_hooks[k] >= m.enc_depth) return true;
  return false;
}

FrameFlops stream_frame_flops(const dvo_model_info& m) {
  FrameFlops f;
  const double n = double(m.height / m.patch_size) * double(m.width / m.patch_size);
  const double patch_values = 3.0 * m.patch_size * m.patch_size;
  f.patch_embed = gemm(n, patch_values, m.enc_dim);
  f.encoder = m.enc_depth * encoder_block(n, m.enc_dim, m.enc_mlp_dim, m.adapter_dim);
  if (model_uses_decoder(m)) {
    f.decoder_embed = gemm(n, m.enc_dim, m.dec_dim);
    f.decoder = m.dec_depth * decoder_block(n, m.dec_dim, m.dec_mlp_dim, m.adapter_dim);
  }
  f.depth_head = m.dpt ? dpt_head(m) : gemm(n, m.dec_dim, double(m.patch_size) * m.patch_size);
  f.pose_head = gemm(n, 2.0 * m.enc_dim, m.pose_hidden_dim) + gemm(n, m.pose_hidden_dim, 6);
  return f;
}

FrameFlops peer_pair_flops(const dvo_model_info& m) {
  FrameFlops f = stream_frame_flops(m);
  f.patch_embed *= 2;
  f.encoder *= 2;
  f.decoder_embed *= 2;  // x = embed(E_cur), y = embed(E_prev); zero when the decoder is skipped
  return f;
}

}  // namespace dvo_bench
