// The model's hyper-parameters, read from the file and checked against each other before any
// buffer is sized from them (a head count that does not divide the width, a hook past the last
// block, sizes whose products would overflow: each is refused with its name).
#pragma once

#include <array>

#include "dvo/dvo.h"

namespace dvo {
namespace fb {
struct HyperParams;
}

struct HParams {
  int img_height = 0, img_width = 0, patch_size = 0;
  int enc_dim = 0, enc_depth = 0, enc_heads = 0, enc_mlp_dim = 0;
  int dec_dim = 0, dec_depth = 0, dec_heads = 0, dec_mlp_dim = 0;
  float norm_eps = 0;
  bool rope = false;
  float rope_base = 0, rope_f0 = 0;
  bool dpt = false;
  std::array<int, 4> dpt_hooks{};
  std::array<int, 4> dpt_layer_dims{};
  int dpt_feature_dim = 0, dpt_last_dim = 0;
  int adapter_dim = 0;
  float adapter_scale = 0;
  int pose_hidden_dim = 0;
  float pose_rot_scale = 0, pose_trans_scale = 0;
  float min_depth = 0, max_depth = 0;
  std::array<float, 3> mean{}, std{};

  int grid_h() const { return img_height / patch_size; }
  int grid_w() const { return img_width / patch_size; }
  int num_patches() const { return grid_h() * grid_w(); }
  int enc_head_dim() const { return enc_dim / enc_heads; }
  int dec_head_dim() const { return dec_dim / dec_heads; }
  int patch_values() const { return patch_size * patch_size * 3; }
  // Hook k reads encoder block dpt_hooks[k] (< enc_depth) or decoder block dpt_hooks[k] - enc_depth.
  bool hook_is_encoder(int k) const { return dpt_hooks[k] < enc_depth; }
  int hook_dim(int k) const { return hook_is_encoder(k) ? enc_dim : dec_dim; }
};

// Reads and validates; on failure returns DVO_ERROR_INVALID_MODEL naming the field.
dvo_status read_hparams(const fb::HyperParams* src, HParams* out);

}  // namespace dvo
