#include "weights.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>

#include "dvo_model_generated.h"
#include "errors.h"
#include "family_enums.h"

namespace dvo {
namespace {

using kernels::Family;
using kernels::WeightType;

std::string shape_string(const int64_t* begin, const int64_t* end) {
  std::string s = "[";
  for (const int64_t* it = begin; it != end; ++it) s += (it == begin ? "" : ", ") + std::to_string(*it);
  return s + "]";
}

// Looks tensors up by name, checks dtype and shape, packs weights for the model's kernel family,
// and records which tensors were used; the first failure sticks.
class Binder {
 public:
  Binder(const ModelFile& file, const HParams& hp, Family family, PackedStorage* storage)
      : file_(file), hp_(hp), family_(family), storage_(storage), used_(file.tensors().size(), false),
        copy_small_tensors_(repacks_every_layer(file, family)) {}

  // An fp32 tensor read as it is stored (norms, biases, positional tables, transposed
  // convolutions): in place, or a heap copy when the open repacks every layer of a mapped file
  // (then no frame touches the mapping: the page cache maps a file in folios of up to 2 MiB, so
  // reading a bias in place would keep the neighbouring weights' pages resident too).
  const float* f32(const std::string& name, std::initializer_list<int64_t> shape) {
    const TensorRecord* t = lookup(name, shape);
    if (!t) return nullptr;
    if (t->dtype != static_cast<int>(fb::DType::F32)) {
      fail_once(fail(DVO_ERROR_UNSUPPORTED, "tensor '%s' has dtype %d; it must be fp32", name.c_str(), t->dtype));
      return nullptr;
    }
    if (packing(t) != fb::Packing::Reference) {
      fail_once(fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' is packed, but only layer weights can be", name.c_str()));
      return nullptr;
    }
    if (!copy_small_tensors_) return reinterpret_cast<const float*>(t->data);
    void* copy = allocate(name, t->bytes);
    if (!copy) return nullptr;
    std::memcpy(copy, t->data, t->bytes);
    file_.release_pages(t->data, t->bytes);
    return static_cast<const float*>(copy);
  }

  LinearW linear(const std::string& prefix, int out, int in, bool bias = true) {
    return linear_shaped(prefix, out, in, {out, in}, bias);
  }

  // A 1x1 convolution [out][1][1][in] used as a Linear layer.
  LinearW conv1x1(const std::string& prefix, int out, int in) {
    return linear_shaped(prefix, out, in, {out, 1, 1, in}, true);
  }

  // The patch embedding: a Conv2d with kernel = stride = p, i.e. a Linear over (ky, kx, c) patches.
  LinearW patch_embed(const std::string& prefix, int out, int p) {
    return linear_shaped(prefix, out, p * p * 3, {out, p, p, 3}, true);
  }

  ConvW conv(const std::string& prefix, int out_c, int kernel, int in_c, bool bias = true) {
    ConvW c;
    c.out_c = out_c;
    c.kernel = kernel;
    c.in_c = in_c;
    const TensorRecord* t = lookup(prefix + ".weight", {out_c, kernel, kernel, in_c});
    const float* b = bias ? f32(prefix + ".bias", {out_c}) : nullptr;
    if (!t || status_ != DVO_OK) return c;
    WeightType type;
    if (!weight_type(prefix, t, /*allow_int8=*/true, &type)) return c;
    // int8: per-output-channel scales; the input map is quantised per tensor, with the file's
    // calibrated scale or, when it has none, the map's own max |x| per frame.
    const float* scales = type == WeightType::kS8 ? int8_scales(prefix, t, out_c, &c.input_scale) : nullptr;
    if (status_ != DVO_OK) return c;
    const fb::Packing file_packing = packing(t);
    const Family file_family = family_of(file_packing);
    if (file_packing == fb::Packing::Reference && kernels::conv_reads_reference_layout(family_, type)) {
      kernels::view_reference_conv(type, t->data, scales, b, out_c, kernel, in_c, &c.packed);  // zero copy
    } else if (file_packing != fb::Packing::Reference && file_family == family_) {
      if (!packed_size_is(prefix, t, kernels::file_conv_bytes(family_, type, out_c, kernel, in_c)) ||
          !kernels::view_packed_conv(family_, type, t->data, b, out_c, kernel, in_c, &c.packed) ||
          !side_scales_match(prefix, c.packed.scales, scales, out_c))
        return c;
    } else {
      // Plain weights for a family with a layout of its own, or a file packed for another family:
      // packed here, from the file's plain layout or from the other family's unpacked.
      if (file_packing != fb::Packing::Reference &&
          !packed_size_is(prefix, t, kernels::file_conv_bytes(file_family, type, out_c, kernel, in_c)))
        return c;
      const std::size_t plain_bytes = std::size_t(out_c) * kernel * kernel * in_c * element_bytes(type);
      if (kernels::conv_reads_reference_layout(family_, type)) {
        // Only a file packed for another family gets here: unpacked straight into the copy that runs.
        void* dst = allocate(prefix + ".weight", plain_bytes);
        if (!dst) return c;
        kernels::unpack_conv(file_family, type, t->data, out_c, kernel, in_c, dst, nullptr);
        kernels::view_reference_conv(type, dst, scales, b, out_c, kernel, in_c, &c.packed);
      } else {
        const void* plain = t->data;
        std::vector<uint8_t> unpacked;
        if (file_packing != fb::Packing::Reference) {
          unpacked.resize(plain_bytes);
          kernels::unpack_conv(file_family, type, t->data, out_c, kernel, in_c, unpacked.data(), nullptr);
          plain = unpacked.data();
        }
        void* dst = allocate(prefix + ".weight", kernels::packed_conv_bytes(family_, type, out_c, kernel, in_c));
        if (!dst) return c;
        kernels::pack_conv(family_, type, plain, scales, b, out_c, kernel, in_c, dst, &c.packed);
      }
      file_.release_pages(t->data, t->bytes);  // the packed copy is what runs
      ++storage_->layers;
    }
    note_scratch(kernels::conv_scratch_bytes(c.packed, hp_.img_width));
    return c;
  }

  ConvTransposeW conv_transpose(const std::string& prefix, int out_c, int kernel, int in_c) {
    ConvTransposeW c;
    c.out_c = out_c;
    c.kernel = kernel;
    c.in_c = in_c;
    c.w = f32(prefix + ".weight", {kernel, kernel, out_c, in_c});
    c.b = f32(prefix + ".bias", {out_c});
    return c;
  }

  NormW norm(const std::string& prefix, int dim) {
    return NormW{f32(prefix + ".weight", {dim}), f32(prefix + ".bias", {dim}), dim};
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
  void fail_once(dvo_status s) {
    if (status_ == DVO_OK) status_ = s;
  }

  // A mapped file with no tensor pre-packed for `family` (a SIMD one): every layer is packed at open.
  static bool repacks_every_layer(const ModelFile& file, Family family) {
    if (!file.mapped() || family == Family::kReference) return false;
    for (const fb::Tensor* t : *file.root()->tensors())
      if (t->packing() != fb::Packing::Reference && family_of(t->packing()) == family) return false;
    return true;
  }

  const fb::Tensor* meta(const TensorRecord* t) const {
    return file_.root()->tensors()->Get(static_cast<flatbuffers::uoffset_t>(t - file_.tensors().data()));
  }
  fb::Packing packing(const TensorRecord* t) const { return meta(t)->packing(); }

  const TensorRecord* lookup(const std::string& name, std::initializer_list<int64_t> shape) {
    if (status_ != DVO_OK) return nullptr;
    const TensorRecord* t = file_.find(name);
    if (!t) {
      fail_once(fail(DVO_ERROR_INVALID_MODEL, "missing tensor '%s'", name.c_str()));
      return nullptr;
    }
    if (!std::equal(t->shape.begin(), t->shape.end(), shape.begin(), shape.end())) {
      fail_once(fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' has shape %s, expected %s", name.c_str(),
                     shape_string(t->shape.data(), t->shape.data() + t->shape.size()).c_str(),
                     shape_string(shape.begin(), shape.end()).c_str()));
      return nullptr;
    }
    used_[static_cast<std::size_t>(t - file_.tensors().data())] = true;
    return t;
  }

  bool weight_type(const std::string& prefix, const TensorRecord* t, bool allow_int8, WeightType* type) {
    switch (static_cast<fb::DType>(t->dtype)) {
      case fb::DType::F32: *type = WeightType::kF32; return true;
      case fb::DType::F16: *type = WeightType::kF16; return true;
      case fb::DType::I8:
        if (allow_int8) {
          *type = WeightType::kS8;
          return true;
        }
        break;
      default: break;
    }
    fail_once(fail(DVO_ERROR_UNSUPPORTED, "tensor '%s.weight' has dtype %d, which this layer cannot use",
                   prefix.c_str(), t->dtype));
    return false;
  }

  // A tensor pre-packed for `family` in the file is exactly that family's layout long (0: the
  // family keeps this layer in the reference layout, so nothing packed for it is valid).
  bool packed_size_is(const std::string& prefix, const TensorRecord* t, std::size_t want) {
    if (t->bytes == want) return true;
    const Family f = family_of(packing(t));
    if (want == 0)
      fail_once(fail(DVO_ERROR_INVALID_MODEL, "tensor '%s.weight' is packed for %s, which keeps this layer in the "
                     "reference layout: the file is corrupt", prefix.c_str(), kernels::family_name(f)));
    else
      fail_once(fail(DVO_ERROR_INVALID_MODEL, "tensor '%s.weight' is packed for %s in %zu bytes; its layout needs %zu",
                     prefix.c_str(), kernels::family_name(f), t->bytes, want));
    return false;
  }

  // The scales a pre-packed int8 layer carries beside its weights are the ones its kernels
  // read: they must be the quantisation table's, which the file check vouched for.
  bool side_scales_match(const std::string& prefix, const float* side, const float* table, int n) {
    if (!table || (side && std::memcmp(side, table, std::size_t(n) * sizeof(float)) == 0)) return true;
    fail_once(fail(DVO_ERROR_INVALID_MODEL, "tensor '%s.weight': its packed scales differ from its quantisation "
                   "table: the file is corrupt", prefix.c_str()));
    return false;
  }

  static std::size_t element_bytes(WeightType t) {
    return t == WeightType::kF32 ? 4 : t == WeightType::kF16 ? 2 : 1;
  }

  // int8 weights carry one positive finite scale per output channel.
  const float* int8_scales(const std::string& prefix, const TensorRecord* t, int out, float* input_scale) {
    const fb::Quantization* q = meta(t)->quant();
    if (!q || !q->scale() || q->scale()->size() != static_cast<flatbuffers::uoffset_t>(out) || q->axis() != 0) {
      fail_once(fail(DVO_ERROR_INVALID_MODEL,
                     "int8 tensor '%s.weight' needs %d per-output-channel scales on axis 0", prefix.c_str(), out));
      return nullptr;
    }
    for (float s : *q->scale()) {
      if (!std::isfinite(s) || s <= 0) {
        fail_once(fail(DVO_ERROR_INVALID_MODEL, "int8 tensor '%s.weight' has a scale %g (must be finite, > 0)",
                       prefix.c_str(), s));
        return nullptr;
      }
    }
    if (q->zero_point())
      for (int z : *q->zero_point())
        if (z != 0) {
          fail_once(fail(DVO_ERROR_UNSUPPORTED, "int8 tensor '%s.weight' is asymmetric (zero point %d)",
                         prefix.c_str(), z));
          return nullptr;
        }
    *input_scale = q->input_scale();
    if (!std::isfinite(*input_scale) || *input_scale < 0) {
      fail_once(fail(DVO_ERROR_INVALID_MODEL, "int8 tensor '%s.weight' has input_scale %g", prefix.c_str(),
                     *input_scale));
      return nullptr;
    }
    return q->scale()->data();
  }

  LinearW linear_shaped(const std::string& prefix, int out, int in, std::initializer_list<int64_t> shape,
                        bool bias) {
    LinearW l;
    l.out = out;
    l.in = in;
    const TensorRecord* t = lookup(prefix + ".weight", shape);
    const float* b = bias ? f32(prefix + ".bias", {out}) : nullptr;
    if (!t || status_ != DVO_OK) return l;
    WeightType type;
    if (!weight_type(prefix, t, /*allow_int8=*/true, &type)) return l;
    float input_scale = 0;
    const float* scales = type == WeightType::kS8 ? int8_scales(prefix, t, out, &input_scale) : nullptr;
    if (status_ != DVO_OK) return l;
    const fb::Packing file_packing = packing(t);
    const Family file_family = family_of(file_packing);
    if (file_packing == fb::Packing::Reference && family_ == Family::kReference) {
      // Zero copy: the reference kernels read the file's row-major weights in place.
      kernels::view_reference_linear(type, t->data, scales, b, out, in, &l.packed);
    } else if (file_packing != fb::Packing::Reference && file_family == family_) {
      if (!packed_size_is(prefix, t, kernels::packed_linear_bytes(family_, type, out, in))) return l;
      if (!kernels::view_packed_linear(family_, type, t->data, b, out, in, &l.packed)) {
        fail_once(fail(DVO_ERROR_UNSUPPORTED, "tensor '%s.weight' is packed for %s, which cannot read it in place",
                       prefix.c_str(), kernels::family_name(family_)));
        return l;
      }
      if (!side_scales_match(prefix, l.packed.scales, scales, out)) return l;
    } else {
      // Plain weights, or a file packed for another family (unpacked to row-major first).
      const void* plain = t->data;
      std::vector<uint8_t> unpacked;
      if (file_packing != fb::Packing::Reference) {
        if (!packed_size_is(prefix, t, kernels::file_linear_bytes(file_family, type, out, in))) return l;
        unpacked.resize(std::size_t(out) * in * element_bytes(type));
        kernels::unpack_linear(file_family, type, t->data, out, in, unpacked.data(), nullptr);
        plain = unpacked.data();
      }
      void* dst = allocate(prefix + ".weight", kernels::packed_linear_bytes(family_, type, out, in));
      if (!dst) return l;
      kernels::pack_linear(family_, type, plain, scales, b, out, in, dst, &l.packed);
      file_.release_pages(t->data, t->bytes);  // the packed copy is what runs
      ++storage_->layers;
    }
    l.packed.act.static_scale = input_scale;
    note_scratch(kernels::linear_scratch_bytes(l.packed, kRowBlock));
    return l;
  }

  void* allocate(const std::string& name, std::size_t bytes) {
    void* p = std::aligned_alloc(64, (std::max<std::size_t>(bytes, 1) + 63) / 64 * 64);
    if (!p) {
      fail_once(fail(DVO_ERROR_OUT_OF_MEMORY, "out of memory: cannot allocate %zu bytes of packed weights for '%s'",
                     bytes, name.c_str()));
      return nullptr;
    }
    // Owned before the list grows: if growing it throws, the block is freed, not leaked.
    std::unique_ptr<uint8_t, void (*)(void*)> block(static_cast<uint8_t*>(p), std::free);
    storage_->blocks.push_back(std::move(block));
    storage_->bytes += bytes;
    return p;
  }

  void note_scratch(std::size_t bytes) { storage_->max_scratch_bytes = std::max(storage_->max_scratch_bytes, bytes); }

  const ModelFile& file_;
  const HParams& hp_;
  Family family_;
  PackedStorage* storage_;
  std::vector<bool> used_;
  const bool copy_small_tensors_;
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
    d.act_proj[k] = b.conv1x1(p + "act_postprocess." + std::to_string(k) + ".0", L[k], hp.hook_dim(k));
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
    fu.out_conv = b.conv1x1(r + ".out_conv", f, f);
  }
  d.head0 = b.conv(p + "head.0", f / 2, 3, f);
  d.head2 = b.conv(p + "head.2", hp.dpt_last_dim, 3, f / 2);
  d.head4 = b.conv1x1(p + "head.4", 1, hp.dpt_last_dim);
  return d;
}

}  // namespace

dvo_status bind_weights(const ModelFile& file, const HParams& hp, kernels::Family family, ModelWeights* out,
                        PackedStorage* storage) {
  Binder b(file, hp, family, storage);
  ModelWeights m;
  const int n = hp.num_patches(), p = hp.patch_size;
  const int de = hp.enc_dim, dd = hp.dec_dim;

  m.patch_embed = b.patch_embed("patch_embed.proj", de, p);
  if (!hp.rope) {
    m.enc_pos = b.f32("enc_pos_embed", {n, de});
    m.dec_pos = b.f32("dec_pos_embed", {n, dd});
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
