#include "weights.h"

#include <string>

#include "dvo_model_generated.h"
#include "errors.h"

namespace dvo {
namespace {

// Looks tensors up by name and records which were used; the first failure sticks.
class Binder {
 public:
  explicit Binder(const ModelFile& file) : file_(file), used_(file.tensors().size(), false) {}

  const float* tensor(const std::string& name, std::initializer_list<int64_t> shape) {
    if (status_ != DVO_OK) return nullptr;
    const TensorRecord* t = file_.find(name);
    if (!t) {
      status_ = fail(DVO_ERROR_INVALID_MODEL, "missing tensor '%s'", name.c_str());
      return nullptr;
    }
    if (t->dtype != static_cast<int>(fb::DType::F32)) {
      status_ = fail(DVO_ERROR_UNSUPPORTED, "tensor '%s' has dtype %d; this runtime runs fp32 models",
                     name.c_str(), t->dtype);
      return nullptr;
    }
    if (!std::equal(t->shape.begin(), t->shape.end(), shape.begin(), shape.end())) {
      status_ = fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' has shape %s, expected %s", name.c_str(),
                     shape_string(t->shape.begin(), t->shape.end()).c_str(),
                     shape_string(shape.begin(), shape.end()).c_str());
      return nullptr;
    }
    used_[static_cast<std::size_t>(t - file_.tensors().data())] = true;
    return reinterpret_cast<const float*>(t->data);
  }

  LinearW linear(const std::string& prefix, int out, int in, bool bias = true) {
    LinearW l;
    l.out = out;
    l.in = in;
    l.w = tensor(prefix + ".weight", {out, in});
    if (bias) l.b = tensor(prefix + ".bias", {out});
    return l;
  }

  NormW norm(const std::string& prefix, int dim) {
    return NormW{tensor(prefix + ".weight", {dim}), tensor(prefix + ".bias", {dim}), dim};
  }

  ConvW conv(const std::string& prefix, int out_c, int kernel, int in_c, bool bias = true) {
    ConvW c;
    c.out_c = out_c;
    c.kernel = kernel;
    c.in_c = in_c;
    c.w = tensor(prefix + ".weight", {out_c, kernel, kernel, in_c});
    if (bias) c.b = tensor(prefix + ".bias", {out_c});
    return c;
  }

  ConvTransposeW conv_transpose(const std::string& prefix, int out_c, int kernel, int in_c) {
    ConvTransposeW c;
    c.out_c = out_c;
    c.kernel = kernel;
    c.in_c = in_c;
    c.w = tensor(prefix + ".weight", {kernel, kernel, out_c, in_c});
    c.b = tensor(prefix + ".bias", {out_c});
    return c;
  }

  dvo_status finish() {
    if (status_ != DVO_OK) return status_;
    for (std::size_t i = 0; i < used_.size(); ++i) {
      if (!used_[i]) {
        const std::string name(file_.tensors()[i].name);
        return fail(DVO_ERROR_INVALID_MODEL, "unexpected tensor '%s' (not used by this architecture)",
                    name.c_str());
      }
    }
    return DVO_OK;
  }

 private:
  template <typename It>
  static std::string shape_string(It begin, It end) {
    std::string s = "[";
    for (It it = begin; it != end; ++it) s += (it == begin ? "" : ", ") + std::to_string(*it);
    return s + "]";
  }

  const ModelFile& file_;
  std::vector<bool> used_;
  dvo_status status_ = DVO_OK;
};

AdapterW bind_adapter(Binder& b, const std::string& block, int dim, int bottleneck) {
  AdapterW a;
  if (bottleneck == 0) return a;
  a.down = b.linear(block + ".adapter.down_proj", bottleneck, dim);
  a.up = b.linear(block + ".adapter.up_proj", dim, bottleneck);
  return a;
}

ResidualUnitW bind_unit(Binder& b, const std::string& prefix, int f) {
  return ResidualUnitW{b.conv(prefix + ".conv1", f, 3, f), b.conv(prefix + ".conv2", f, 3, f)};
}

DptW bind_dpt(Binder& b, const HParams& hp) {
  DptW d;
  const std::string p = "depth_head.";
  const auto& L = hp.dpt_layer_dims;
  const int f = hp.dpt_feature_dim;
  for (int k = 0; k < 4; ++k)
    d.act_proj[k] = b.conv(p + "act_postprocess." + std::to_string(k) + ".0", L[k], 1, hp.hook_dim(k));
  d.act_up[0] = b.conv_transpose(p + "act_postprocess.0.1", L[0], 4, L[0]);
  d.act_up[1] = b.conv_transpose(p + "act_postprocess.1.1", L[1], 2, L[1]);
  d.act_down = b.conv(p + "act_postprocess.3.1", L[3], 3, L[3]);
  for (int k = 0; k < 4; ++k)
    d.layer_rn[k] = b.conv(p + "scratch.layer" + std::to_string(k + 1) + "_rn", f, 3, L[k], /*bias=*/false);
  for (int k = 0; k < 4; ++k) {
    const std::string r = p + "scratch.refinenet" + std::to_string(k + 1);
    FusionW& fu = d.refine[k];
    fu.has_skip_unit = k != 3;
    if (fu.has_skip_unit) fu.unit1 = bind_unit(b, r + ".resConfUnit1", f);
    fu.unit2 = bind_unit(b, r + ".resConfUnit2", f);
    fu.out_conv = b.conv(r + ".out_conv", f, 1, f);
  }
  d.head0 = b.conv(p + "head.0", f / 2, 3, f);
  d.head2 = b.conv(p + "head.2", hp.dpt_last_dim, 3, f / 2);
  d.head4 = b.conv(p + "head.4", 1, 1, hp.dpt_last_dim);
  return d;
}

}  // namespace

dvo_status bind_weights(const ModelFile& file, const HParams& hp, ModelWeights* out) {
  Binder b(file);
  ModelWeights m;
  const int n = hp.num_patches(), p = hp.patch_size;
  const int de = hp.enc_dim, dd = hp.dec_dim;

  m.patch_embed.out = de;
  m.patch_embed.in = hp.patch_values();
  m.patch_embed.w = b.tensor("patch_embed.proj.weight", {de, p, p, 3});
  m.patch_embed.b = b.tensor("patch_embed.proj.bias", {de});
  if (!hp.rope) {
    m.enc_pos = b.tensor("enc_pos_embed", {n, de});
    m.dec_pos = b.tensor("dec_pos_embed", {n, dd});
  }
  for (int i = 0; i < hp.enc_depth; ++i) {
    const std::string blk = "enc_blocks." + std::to_string(i);
    EncoderBlockW e;
    e.norm1 = b.norm(blk + ".norm1", de);
    e.qkv = b.linear(blk + ".attn.qkv", 3 * de, de);
    e.proj = b.linear(blk + ".attn.proj", de, de);
    e.norm2 = b.norm(blk + ".norm2", de);
    e.fc1 = b.linear(blk + ".mlp.fc1", hp.enc_mlp_dim, de);
    e.fc2 = b.linear(blk + ".mlp.fc2", de, hp.enc_mlp_dim);
    e.adapter = bind_adapter(b, blk, de, hp.adapter_dim);
    m.enc.push_back(e);
  }
  m.enc_norm = b.norm("enc_norm", de);
  m.decoder_embed = b.linear("decoder_embed", dd, de);
  for (int i = 0; i < hp.dec_depth; ++i) {
    const std::string blk = "dec_blocks." + std::to_string(i);
    DecoderBlockW d;
    d.norm1 = b.norm(blk + ".norm1", dd);
    d.qkv = b.linear(blk + ".attn.qkv", 3 * dd, dd);
    d.proj = b.linear(blk + ".attn.proj", dd, dd);
    d.cross_q = b.linear(blk + ".cross_attn.projq", dd, dd);
    d.cross_k = b.linear(blk + ".cross_attn.projk", dd, dd);
    d.cross_v = b.linear(blk + ".cross_attn.projv", dd, dd);
    d.cross_proj = b.linear(blk + ".cross_attn.proj", dd, dd);
    d.norm2 = b.norm(blk + ".norm2", dd);
    d.norm3 = b.norm(blk + ".norm3", dd);
    d.norm_y = b.norm(blk + ".norm_y", dd);
    d.fc1 = b.linear(blk + ".mlp.fc1", hp.dec_mlp_dim, dd);
    d.fc2 = b.linear(blk + ".mlp.fc2", dd, hp.dec_mlp_dim);
    d.adapter = bind_adapter(b, blk, dd, hp.adapter_dim);
    m.dec.push_back(d);
  }
  m.dec_norm = b.norm("dec_norm", dd);
  if (hp.dpt)
    m.dpt = bind_dpt(b, hp);
  else
    m.linear_head = b.linear("depth_head.proj", p * p, dd);
  m.pose_fc1 = b.linear("pose_head.fc1", hp.pose_hidden_dim, 2 * de);
  m.pose_fc2 = b.linear("pose_head.fc2", 6, hp.pose_hidden_dim);
  DVO_RETURN_IF_ERROR(b.finish());
  *out = std::move(m);
  return DVO_OK;
}

}  // namespace dvo
