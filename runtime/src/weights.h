// Typed views of the model's tensors, bound by their PyTorch names at model open. Binding checks
// that each tensor exists, is fp32 and has exactly the shape the architecture needs, and that the
// file holds no tensor the architecture does not use: a converter bug or a wrong file is refused
// at open, never discovered mid-stream.
#pragma once

#include <cstdlib>
#include <memory>
#include <vector>

#include "dvo/kernels/linear.h"
#include "hparams.h"
#include "model_file.h"

namespace dvo {

struct LinearW {  // y = x W^T + b, W [out][in] (fp32, fp16 or int8 in the file)
  kernels::PackedLinear packed;  // ready for the model's kernel family
  int out = 0, in = 0;
};

struct NormW {
  const float* gamma = nullptr;
  const float* beta = nullptr;
  int dim = 0;
};

struct ConvW {  // k x k convolution, OHWI (fp32, fp16 or int8 with per-channel scales in the file)
  kernels::PackedConv packed;
  int out_c = 0, kernel = 0, in_c = 0;
  float input_scale = 0;  // int8: the calibrated scale of the input map; 0: per frame (dynamic)
};

struct ConvTransposeW {  // [kh][kw][Cout][Cin], fp32 (tiny: never quantised)
  const float* w = nullptr;
  const float* b = nullptr;
  int out_c = 0, kernel = 0, in_c = 0;
};

struct AdapterW {
  LinearW down, up;
};

struct EncoderBlockW {
  NormW norm1, norm2;
  LinearW qkv, proj, fc1, fc2;
  AdapterW adapter;  // empty when adapter_dim == 0
};

struct DecoderBlockW {
  NormW norm1, norm2, norm3, norm_y;
  LinearW qkv, proj;
  LinearW cross_q, cross_k, cross_v, cross_proj;
  LinearW fc1, fc2;
  AdapterW adapter;
};

struct ResidualUnitW {
  ConvW conv1, conv2;
};

struct FusionW {
  bool has_skip_unit = false;  // refinenet4 has no resConfUnit1
  ResidualUnitW unit1, unit2;
  LinearW out_conv;  // 1x1
};

struct DptW {
  LinearW act_proj[4];      // act_postprocess.{k}.0: 1x1 to layer_dims[k]
  ConvTransposeW act_up[2]; // act_postprocess.{0,1}.1: k4s4, k2s2
  ConvW act_down;           // act_postprocess.3.1: 3x3 stride 2
  ConvW layer_rn[4];        // scratch.layer{k+1}_rn, no bias
  FusionW refine[4];        // scratch.refinenet{k+1}
  ConvW head0, head2;
  LinearW head4;            // 1x1 to one channel
};

struct ModelWeights {
  LinearW patch_embed;         // [enc_dim][patch*patch*3], columns (ky, kx, c)
  const float* enc_pos = nullptr;  // [N][enc_dim], cosine only
  const float* dec_pos = nullptr;  // [N][dec_dim], cosine only
  std::vector<EncoderBlockW> enc;
  NormW enc_norm;
  LinearW decoder_embed;
  std::vector<DecoderBlockW> dec;
  NormW dec_norm;
  LinearW linear_head;         // linear depth head
  DptW dpt;                    // DPT depth head
  LinearW pose_fc1, pose_fc2;
};

// Weights repacked at open for a kernel family (the file's bytes stay mapped and untouched).
struct PackedStorage {
  std::vector<std::unique_ptr<uint8_t, void (*)(void*)>> blocks;
  std::size_t bytes = 0;
  int layers = 0;
  // Largest per-thread scratch any layer needs, for kRowBlock rows (linear) or one conv row.
  std::size_t max_scratch_bytes = 0;
};

// Rows per linear_run call: the runtime feeds kernels at most this many rows at a time, so
// per-thread kernel scratch is sized for it once.
constexpr int kRowBlock = 64;

dvo_status bind_weights(const ModelFile& file, const HParams& hp, kernels::Family family, ModelWeights* out,
                        PackedStorage* storage);

}  // namespace dvo
