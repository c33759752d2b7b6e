#include "hparams.h"

#include <cmath>

#include "dvo_model_generated.h"
#include "errors.h"

namespace dvo {
namespace {

// Caps that keep every buffer-size product far from overflow; no real model comes close.
constexpr int kMaxResolution = 8192;
constexpr int kMaxDim = 16384;
constexpr int kMaxDepth = 256;

dvo_status check_range(const char* name, int v, int lo, int hi) {
  if (v < lo || v > hi)
    return fail(DVO_ERROR_INVALID_MODEL, "hyper-parameter %s = %d is outside [%d, %d]", name, v, lo, hi);
  return DVO_OK;
}

dvo_status check_finite_positive(const char* name, float v) {
  if (!std::isfinite(v) || v <= 0)
    return fail(DVO_ERROR_INVALID_MODEL, "hyper-parameter %s = %g must be finite and > 0", name, v);
  return DVO_OK;
}

}  // namespace

dvo_status read_hparams(const fb::HyperParams* s, HParams* out) {
  HParams h;
  h.img_height = s->img_height();
  h.img_width = s->img_width();
  h.patch_size = s->patch_size();
  h.enc_dim = s->enc_dim();
  h.enc_depth = s->enc_depth();
  h.enc_heads = s->enc_heads();
  h.enc_mlp_dim = s->enc_mlp_dim();
  h.dec_dim = s->dec_dim();
  h.dec_depth = s->dec_depth();
  h.dec_heads = s->dec_heads();
  h.dec_mlp_dim = s->dec_mlp_dim();
  h.norm_eps = s->norm_eps();
  h.rope = s->pos_embed() == fb::PosEmbed::RoPE;
  h.rope_base = s->rope_base();
  h.rope_f0 = s->rope_f0();
  h.dpt = s->depth_head() == fb::DepthHead::DPT;
  h.dpt_feature_dim = s->dpt_feature_dim();
  h.dpt_last_dim = s->dpt_last_dim();
  h.adapter_dim = s->adapter_dim();
  h.adapter_scale = s->adapter_scale();
  h.pose_hidden_dim = s->pose_hidden_dim();
  h.pose_rot_scale = s->pose_rot_scale();
  h.pose_trans_scale = s->pose_trans_scale();
  h.min_depth = s->min_depth();
  h.max_depth = s->max_depth();

  if (static_cast<int>(s->pos_embed()) > static_cast<int>(fb::PosEmbed::MAX))
    return fail(DVO_ERROR_UNSUPPORTED, "positional embedding %d is not known to this runtime",
                static_cast<int>(s->pos_embed()));
  if (static_cast<int>(s->depth_head()) > static_cast<int>(fb::DepthHead::MAX))
    return fail(DVO_ERROR_UNSUPPORTED, "depth head %d is not known to this runtime",
                static_cast<int>(s->depth_head()));
  DVO_RETURN_IF_ERROR(check_range("patch_size", h.patch_size, 1, 64));
  DVO_RETURN_IF_ERROR(check_range("img_height", h.img_height, h.patch_size, kMaxResolution));
  DVO_RETURN_IF_ERROR(check_range("img_width", h.img_width, h.patch_size, kMaxResolution));
  if (h.img_height % h.patch_size || h.img_width % h.patch_size)
    return fail(DVO_ERROR_INVALID_MODEL, "resolution %dx%d is not a multiple of patch_size %d",
                h.img_width, h.img_height, h.patch_size);
  DVO_RETURN_IF_ERROR(check_range("enc_dim", h.enc_dim, 1, kMaxDim));
  DVO_RETURN_IF_ERROR(check_range("enc_depth", h.enc_depth, 1, kMaxDepth));
  DVO_RETURN_IF_ERROR(check_range("enc_heads", h.enc_heads, 1, h.enc_dim));
  DVO_RETURN_IF_ERROR(check_range("enc_mlp_dim", h.enc_mlp_dim, 1, 8 * kMaxDim));
  DVO_RETURN_IF_ERROR(check_range("dec_dim", h.dec_dim, 1, kMaxDim));
  DVO_RETURN_IF_ERROR(check_range("dec_depth", h.dec_depth, 1, kMaxDepth));
  DVO_RETURN_IF_ERROR(check_range("dec_heads", h.dec_heads, 1, h.dec_dim));
  DVO_RETURN_IF_ERROR(check_range("dec_mlp_dim", h.dec_mlp_dim, 1, 8 * kMaxDim));
  if (h.enc_dim % h.enc_heads)
    return fail(DVO_ERROR_INVALID_MODEL, "enc_heads %d does not divide enc_dim %d", h.enc_heads, h.enc_dim);
  if (h.dec_dim % h.dec_heads)
    return fail(DVO_ERROR_INVALID_MODEL, "dec_heads %d does not divide dec_dim %d", h.dec_heads, h.dec_dim);
  DVO_RETURN_IF_ERROR(check_finite_positive("norm_eps", h.norm_eps));
  if (h.rope) {
    DVO_RETURN_IF_ERROR(check_finite_positive("rope_base", h.rope_base));
    DVO_RETURN_IF_ERROR(check_finite_positive("rope_f0", h.rope_f0));
    if (h.enc_head_dim() % 4 || h.dec_head_dim() % 4)
      return fail(DVO_ERROR_INVALID_MODEL, "RoPE needs head dims divisible by 4 (encoder %d, decoder %d)",
                  h.enc_head_dim(), h.dec_head_dim());
  } else if (h.enc_dim % 4 || h.dec_dim % 4) {
    return fail(DVO_ERROR_INVALID_MODEL, "cosine embeddings need dims divisible by 4 (%d, %d)", h.enc_dim,
                h.dec_dim);
  }
  if (h.dpt) {
    if (h.patch_size != 16)
      return fail(DVO_ERROR_INVALID_MODEL, "the DPT head upsamples by 16 but patch_size is %d", h.patch_size);
    const auto* hooks = s->dpt_hooks();
    const auto* dims = s->dpt_layer_dims();
    if (!hooks || hooks->size() != 4) return fail(DVO_ERROR_INVALID_MODEL, "dpt_hooks must hold 4 indices");
    if (!dims || dims->size() != 4) return fail(DVO_ERROR_INVALID_MODEL, "dpt_layer_dims must hold 4 values");
    for (int k = 0; k < 4; ++k) {
      h.dpt_hooks[k] = hooks->Get(k);
      h.dpt_layer_dims[k] = dims->Get(k);
      DVO_RETURN_IF_ERROR(check_range("dpt_hooks[k]", h.dpt_hooks[k], 0, h.enc_depth + h.dec_depth - 1));
      DVO_RETURN_IF_ERROR(check_range("dpt_layer_dims[k]", h.dpt_layer_dims[k], 1, kMaxDim));
    }
    DVO_RETURN_IF_ERROR(check_range("dpt_feature_dim", h.dpt_feature_dim, 2, kMaxDim));
    DVO_RETURN_IF_ERROR(check_range("dpt_last_dim", h.dpt_last_dim, 1, kMaxDim));
  }
  DVO_RETURN_IF_ERROR(check_range("adapter_dim", h.adapter_dim, 0, kMaxDim));
  if (h.adapter_dim > 0 && !std::isfinite(h.adapter_scale))
    return fail(DVO_ERROR_INVALID_MODEL, "adapter_scale is not finite");
  DVO_RETURN_IF_ERROR(check_range("pose_hidden_dim", h.pose_hidden_dim, 1, kMaxDim));
  if (!std::isfinite(h.pose_rot_scale) || !std::isfinite(h.pose_trans_scale))
    return fail(DVO_ERROR_INVALID_MODEL, "pose scales must be finite");
  DVO_RETURN_IF_ERROR(check_finite_positive("min_depth", h.min_depth));
  DVO_RETURN_IF_ERROR(check_finite_positive("max_depth", h.max_depth));
  if (h.min_depth >= h.max_depth)
    return fail(DVO_ERROR_INVALID_MODEL, "min_depth %g must be below max_depth %g", h.min_depth, h.max_depth);
  if (s->depth_activation() != fb::DepthActivation::SigmoidDisparity)
    return fail(DVO_ERROR_UNSUPPORTED, "depth activation %d is not known to this runtime",
                static_cast<int>(s->depth_activation()));
  if (!s->mean() || s->mean()->size() != 3 || !s->std() || s->std()->size() != 3)
    return fail(DVO_ERROR_INVALID_MODEL, "mean and std must hold 3 values (RGB)");
  for (int c = 0; c < 3; ++c) {
    h.mean[c] = s->mean()->Get(c);
    h.std[c] = s->std()->Get(c);
    if (!std::isfinite(h.mean[c])) return fail(DVO_ERROR_INVALID_MODEL, "mean[%d] is not finite", c);
    DVO_RETURN_IF_ERROR(check_finite_positive("std[c]", h.std[c]));
  }
  *out = h;
  return DVO_OK;
}

}  // namespace dvo
