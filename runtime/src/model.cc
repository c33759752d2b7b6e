#include "model.h"

#include <chrono>
#include <cstdlib>
#include <cstring>

#include "dvo_model_generated.h"
#include "errors.h"
#include "family_enums.h"

namespace dvo {

namespace {
double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// "reference, x86_avx2, ..., auto": what DVO_KERNELS accepts.
std::string family_choices() {
  std::string s;
  for (kernels::Family f : kernels::kAllFamilies) s += std::string(kernels::family_name(f)) + ", ";
  return s + "auto";
}
}  // namespace

dvo_status Model::open_file(const char* path, const dvo_model_options& options) {
  const auto t0 = std::chrono::steady_clock::now();
  DVO_RETURN_IF_ERROR(choose_family(options));
  DVO_RETURN_IF_ERROR(file_.open_file(path));
  const dvo_status s = finish_open();
  load_ms_ = ms_since(t0);
  return s == DVO_OK ? s : add_context(s, path);
}

dvo_status Model::open_memory(const void* data, std::size_t size, const dvo_model_options& options) {
  const auto t0 = std::chrono::steady_clock::now();
  DVO_RETURN_IF_ERROR(choose_family(options));
  DVO_RETURN_IF_ERROR(file_.open_memory(data, size));
  const dvo_status s = finish_open();
  load_ms_ = ms_since(t0);
  return s;
}

// Explicit option first, then DVO_KERNELS, then the fastest family this CPU runs.
dvo_status Model::choose_family(const dvo_model_options& options) {
  using kernels::Family;
  const int requested = raw_enum_value(options.kernels);
  if (requested < DVO_KERNELS_AUTO || requested > DVO_KERNELS_AUTO + kernels::kNumFamilies)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "kernels = %d is not a dvo_kernels value (%d to %d)", requested,
                DVO_KERNELS_AUTO, DVO_KERNELS_AUTO + kernels::kNumFamilies);
  if (options.kernels != DVO_KERNELS_AUTO) {
    family_ = family_of(options.kernels);
  } else if (const char* env = std::getenv("DVO_KERNELS"); env && *env && std::strcmp(env, "auto") != 0) {
    if (!kernels::parse_family(env, &family_))
      return fail(DVO_ERROR_INVALID_ARGUMENT, "DVO_KERNELS=%s is not a kernel family (%s)", env,
                  family_choices().c_str());
  } else {
    family_ = kernels::best_family();
  }
  if (!kernels::family_runs_here(family_))
    return fail(DVO_ERROR_UNSUPPORTED, "kernel family %s cannot run on this CPU or is not in this build",
                kernels::family_name(family_));
  float_ops_ = &kernels::float_ops(family_);
  return DVO_OK;
}

dvo_status Model::finish_open() {
  const fb::Model* root = file_.root();
  DVO_RETURN_IF_ERROR(read_hparams(root->hparams(), &hp_));
  // The binder's tensor names and layer tables, and the packed weights' block list, are standard
  // containers: an allocation failure there throws, and is returned as OUT_OF_MEMORY (the blocks
  // already packed are owned by packed_ and freed with the model).
  DVO_RETURN_IF_ERROR(catch_alloc_failure("the weight bindings (tensor names, layer tables)", [&] {
    return bind_weights(file_, hp_, family_, &w_, &packed_);
  }));
  return catch_alloc_failure("the model's name and variant", [&] {
    name_ = root->name() ? root->name()->str() : "";
    variant_ = root->variant() ? root->variant()->str() : "";
    return DVO_OK;
  });
}

bool Model::depth_uses_decoder() const {
  if (!hp_.dpt) return true;
  for (int k = 0; k < 4; ++k)
    if (!hp_.hook_is_encoder(k)) return true;
  return false;
}

}  // namespace dvo
