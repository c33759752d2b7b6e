// The CroCo-DVO stages, by name, written in ops (ops.h). Each runs in planning and in running
// mode alike (exec_context.h). Shapes: N tokens (row-major over the patch grid), De / Dd the
// encoder / decoder widths.
#pragma once

#include "model.h"
#include "ops.h"

namespace dvo::stages {

// DPT hook outputs: hooks[k] is the token matrix hook k reads (set by the stage that owns it).
struct Hooks {
  ops::Mat mat[4];
  bool set[4] = {false, false, false, false};
};

// 8-bit image -> patch matrix [N][patch*patch*3] (resized and normalised).
struct ImageInput {
  const uint8_t* data = nullptr;
  int width = 0, height = 0;
  std::ptrdiff_t stride = 0;
  bool bgr = false;
};
void preprocess(ExecContext& ctx, const Model& m, const ImageInput& image, const ops::Mat& patches);

// patches -> x [N][De]: patch embedding, cosine positions, the encoder blocks, enc_norm (in place).
void encoder(ExecContext& ctx, const Model& m, const ops::RopeTables* rope, const ops::Mat& patches,
             const ops::Mat& x, Hooks* hooks);

// enc tokens -> decoder embedding [N][Dd] (+ cosine positions): the frame's decoder input, and
// the memory the next frame decodes against.
void decoder_embed(ExecContext& ctx, const Model& m, const ops::Mat& enc, const ops::Mat& emb);

// x (a copy of this frame's embedding) decoded against memory y; dec_norm at the end.
void decoder(ExecContext& ctx, const Model& m, const ops::RopeTables* rope, const ops::Mat& x,
             const ops::Mat& y, Hooks* hooks);

// Decoder tokens -> depth [H][W] through the per-token linear head.
void linear_depth_head(ExecContext& ctx, const Model& m, const ops::Mat& tokens, Buffer depth);

// Hook tokens -> depth [H][W] through the DPT head.
void dpt_depth_head(ExecContext& ctx, const Model& m, const Hooks& hooks, Buffer depth);

// Encoder tokens of the previous and current frame -> raw pose [6] (scaled axis-angle, translation).
void pose_head(ExecContext& ctx, const Model& m, const ops::Mat& enc_prev, const ops::Mat& enc_cur,
               Buffer pose6);

// The frame's grey copy [H][W] at the model's resolution (read by the self-check and the pose
// refinement; the next frame's previous image).
void grey_frame(ExecContext& ctx, const Model& m, const ImageInput& image, Buffer grey);

// Photometric pose refinement (options.pose_refine): pose_T (T_prev_cur, [R | t] 3x4 row-major,
// double) corrected in place by Gauss-Newton on grey_cur against grey_prev warped through depth,
// from the lowest-cost of its head pose, the identity and `velocity` (double [13]: the previous
// frame's refined T, then 1 when there is one; updated here); `confidence` (float [1]) gets the
// share of the frame's pixels the pose explains, -1 on the first frame of a stream, where pose_T
// stays the identity.
void pose_refine(ExecContext& ctx, const Model& m, const float intrinsics[4], bool have_prev, Buffer grey_cur,
                 Buffer grey_prev, Buffer depth, Buffer pose_T, Buffer velocity, Buffer confidence);

// The self-check (docs/EVALUATION.md): the previous frame (grey_prev, prev_depth) warped by the
// current depth and pose_T into confidence [H][W] and score [quality, valid, photometric, D_diff,
// consistent]; then depth is kept in prev_depth.
void self_check(ExecContext& ctx, const Model& m, const float intrinsics[4], bool have_prev, Buffer depth,
                Buffer pose_T, Buffer grey_cur, Buffer grey_prev, Buffer prev_depth, Buffer confidence, Buffer score);

}  // namespace dvo::stages
