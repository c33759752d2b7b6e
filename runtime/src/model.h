// An opened, verified model: the file, its hyper-parameters and the weights bound by name.
// Immutable after open, so sessions on several threads can share it.
#pragma once

#include <memory>
#include <string>

#include "dvo/kernels/float_ops.h"
#include "hparams.h"
#include "model_file.h"
#include "weights.h"

namespace dvo {

class Model {
 public:
  dvo_status open_file(const char* path, const dvo_model_options& options);
  dvo_status open_memory(const void* data, std::size_t size, const dvo_model_options& options);

  kernels::Family family() const { return family_; }
  // The family's float ops (attention, LayerNorm, GELU), looked up once when the family is chosen.
  const kernels::FloatOps& float_ops() const { return *float_ops_; }
  const PackedStorage& packed() const { return packed_; }
  double load_ms() const { return load_ms_; }

  const HParams& hparams() const { return hp_; }
  const ModelWeights& weights() const { return w_; }
  const ModelFile& file() const { return file_; }
  const std::string& name() const { return name_; }
  const std::string& variant() const { return variant_; }
  // True when some DPT hook reads a decoder block, i.e. depth needs the decoder at all
  // (DPT(E) reads only the encoder, and the decoder is skipped).
  bool depth_uses_decoder() const;

 private:
  dvo_status choose_family(const dvo_model_options& options);
  dvo_status finish_open();

  ModelFile file_;
  kernels::Family family_ = kernels::Family::kReference;
  const kernels::FloatOps* float_ops_ = &kernels::float_ops(kernels::Family::kReference);
  PackedStorage packed_;
  double load_ms_ = 0;
  HParams hp_;
  ModelWeights w_;
  std::string name_, variant_;
};

}  // namespace dvo
