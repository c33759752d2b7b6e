// Analytic FLOP count of CroCo-DVO, from the model's hyper-parameters (dvo_model_info).
//
// Convention: a multiply-add is 2 FLOP, and only multiply-adds are counted: every Linear, the
// attention products (q k^T and softmax(.) v), and every convolution of the DPT head. Element-wise
// work (LayerNorm, GELU, softmax, biases, residual adds, bilinear resizes, positions) is left out:
// it is well under 1 % of the total for every configuration in models/crocodvo/config.py.
// The count follows what the runtime computes (flops.cc derives each term).
#pragma once

#include "dvo/dvo.h"

namespace dvo_bench {

// One stream frame, split like dvo_session_stats' stages (plus the finer parts of each).
struct FrameFlops {
  double patch_embed = 0;    // stage "encoder"
  double encoder = 0;        // stage "encoder": blocks (+ attention)
  double decoder_embed = 0;  // stage "decoder": decoder_embed of the new frame only (prev is cached)
  double decoder = 0;        // stage "decoder": blocks (self + cross attention, MLP, adapters)
  double depth_head = 0;     // linear or DPT
  double pose_head = 0;

  double encoder_stage() const { return patch_embed + encoder; }
  double decoder_stage() const { return decoder_embed + decoder; }
  double total() const { return patch_embed + encoder + decoder_embed + decoder + depth_head + pose_head; }
};

// Does any output depend on the decoder (a linear head, or a DPT hook past the encoder)?
bool model_uses_decoder(const dvo_model_info& info);

// What the session computes for one pushed frame: one encoder pass, decoder_embed of that frame,
// the decoder against the cached previous embedding (if the depth head needs it), depth and pose.
FrameFlops stream_frame_flops(const dvo_model_info& info);

// What a pair model (PyTorch's CroCoDVO.forward, the ONNX export) computes per pair: both frames
// through patch embedding, encoder and decoder_embed, then one decoder, depth head and pose head.
FrameFlops peer_pair_flops(const dvo_model_info& info);

}  // namespace dvo_bench
