#include "hparams.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <initializer_list>

#include "dvo_model_generated.h"
#include "errors.h"

namespace dvo {
namespace {

// Per-field caps: no real model comes close (ViT-L is 1024 wide, 24 deep).
constexpr int kMaxResolution = 8192;
constexpr int kMaxDim = 16384;
constexpr int kMaxDepth = 256;

// The per-field caps alone do not bound the products the runtime forms from them. The buffers a
// session plans are checked by the memory plan itself (MemoryPlan::kMaxBufferBytes: at most
// 2^31 - 1 elements each, refused at session creation, naming the buffer). What is left here are
// the products that are no buffer: weight matrices (row_grain(out * in) is an int product) and
// the attention's heads x tokens parallel range, each at most 2^31 - 1.
constexpr int64_t kMaxElements = INT32_MAX;
// Normalised pixels and RoPE angles are float: keep them far below FLT_MAX (3.4e38).
constexpr double kMaxFiniteMagnitude = 1e30;
static_assert(sizeof(std::size_t) >= 8, "the memory plan's bound assumes a 64-bit size_t");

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

// Product of non-negative factors, or -1 when it overflows int64.
int64_t checked_product(std::initializer_list<int64_t> factors) {
  int64_t n = 1;
  for (int64_t f : factors)
    if (f < 0 || __builtin_mul_overflow(n, f, &n)) return -1;
  return n;
}

dvo_status check_elements(const char* what, std::initializer_list<int64_t> factors) {
  const int64_t n = checked_product(factors);
  if (n < 0 || n > kMaxElements) {
    char count[32];
    if (n < 0)
      std::snprintf(count, sizeof(count), "more than 2^63");
    else
      std::snprintf(count, sizeof(count), "%lld", static_cast<long long>(n));
    return fail(DVO_ERROR_INVALID_MODEL,
                "hyper-parameters give %s of %s elements, above this runtime's 2^31-1 "
                "(resolution or widths too large)",
                what, count);
  }
  return DVO_OK;
}

// The products of hyper-parameters that are not buffers (those the memory plan checks): weight
// matrices and parallel ranges; then the float ranges of RoPE angles and normalised pixels.
dvo_status check_derived_sizes(const HParams& h) {
  const int64_t n = int64_t(h.grid_h()) * h.grid_w();
  const int64_t de = h.enc_dim, dd = h.dec_dim, p = h.patch_size;
  // ops::attention's work items: heads x query ranges, at most heads x tokens.
  DVO_RETURN_IF_ERROR(check_elements("the encoder attention range (heads x tokens)", {h.enc_heads, n}));
  DVO_RETURN_IF_ERROR(check_elements("the decoder attention range (heads x tokens)", {h.dec_heads, n}));
  // Weight matrices (row_grain(out * in) is an int product).
  DVO_RETURN_IF_ERROR(check_elements("the patch embedding weight", {de, p * p * 3}));
  DVO_RETURN_IF_ERROR(check_elements("the encoder qkv weight", {3, de, de}));
  DVO_RETURN_IF_ERROR(check_elements("the encoder MLP weight", {h.enc_mlp_dim, de}));
  DVO_RETURN_IF_ERROR(check_elements("the decoder qkv weight", {3, dd, dd}));
  DVO_RETURN_IF_ERROR(check_elements("the decoder MLP weight", {h.dec_mlp_dim, dd}));
  DVO_RETURN_IF_ERROR(check_elements("the decoder embedding weight", {dd, de}));
  DVO_RETURN_IF_ERROR(check_elements("the pose head weight", {h.pose_hidden_dim, 2, de}));
  DVO_RETURN_IF_ERROR(check_elements("the linear depth head weight", {p * p, dd}));
  if (h.dpt) {
    const int64_t f = h.dpt_feature_dim, last = h.dpt_last_dim;
    for (int k = 0; k < 4; ++k) {
      const int64_t l = h.dpt_layer_dims[k];
      DVO_RETURN_IF_ERROR(check_elements("a DPT projection weight", {l, h.hook_dim(k)}));
      DVO_RETURN_IF_ERROR(check_elements("a DPT layer_rn weight", {f, 9, l}));
      DVO_RETURN_IF_ERROR(check_elements("a DPT resampling weight", {16, l, l}));
    }
    DVO_RETURN_IF_ERROR(check_elements("a DPT refinement weight", {f, 9, f}));
    DVO_RETURN_IF_ERROR(check_elements("a DPT head weight", {last, 9, f}));
  }
  if (h.rope) {
    // inv_freq = f0 / base^e with e in [0, 1): at most f0 * max(1, 1 / base); angles reach
    // (max_pos - 1) times that and must stay finite floats (cos/sin of +-inf is NaN).
    const double max_pos = std::max(h.grid_h(), h.grid_w());
    const double angle = max_pos * double(h.rope_f0) * std::max(1.0, 1.0 / double(h.rope_base));
    if (!(angle <= kMaxFiniteMagnitude))
      return fail(DVO_ERROR_INVALID_MODEL,
                  "RoPE angles reach %g (rope_f0 %g, rope_base %g, %g positions): not finite in float",
                  angle, h.rope_f0, h.rope_base, max_pos);
  }
  for (int c = 0; c < 3; ++c) {
    // A pixel in [0, 1] normalises to at most (1 + |mean|) / std in magnitude.
    const double v = (1.0 + std::fabs(double(h.mean[c]))) / double(h.std[c]);
    if (!(v <= kMaxFiniteMagnitude))
      return fail(DVO_ERROR_INVALID_MODEL,
                  "mean[%d] = %g and std[%d] = %g normalise pixels to %g: not finite in float", c, h.mean[c], c,
                  h.std[c], v);
  }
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
      char hook_name[32], dim_name[32];
      std::snprintf(hook_name, sizeof(hook_name), "dpt_hooks[%d]", k);
      std::snprintf(dim_name, sizeof(dim_name), "dpt_layer_dims[%d]", k);
      DVO_RETURN_IF_ERROR(check_range(hook_name, h.dpt_hooks[k], 0, h.enc_depth + h.dec_depth - 1));
      DVO_RETURN_IF_ERROR(check_range(dim_name, h.dpt_layer_dims[k], 1, kMaxDim));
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
    char std_name[16];
    std::snprintf(std_name, sizeof(std_name), "std[%d]", c);
    DVO_RETURN_IF_ERROR(check_finite_positive(std_name, h.std[c]));
  }
  DVO_RETURN_IF_ERROR(check_derived_sizes(h));
  *out = h;
  return DVO_OK;
}

}  // namespace dvo
