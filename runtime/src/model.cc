#include "model.h"

#include "dvo_model_generated.h"
#include "errors.h"

namespace dvo {

dvo_status Model::open_file(const char* path) {
  DVO_RETURN_IF_ERROR(file_.open_file(path));
  const dvo_status s = finish_open();
  return s == DVO_OK ? s : add_context(s, path);
}

dvo_status Model::open_memory(const void* data, std::size_t size) {
  DVO_RETURN_IF_ERROR(file_.open_memory(data, size));
  return finish_open();
}

dvo_status Model::finish_open() {
  const fb::Model* root = file_.root();
  DVO_RETURN_IF_ERROR(read_hparams(root->hparams(), &hp_));
  DVO_RETURN_IF_ERROR(bind_weights(file_, hp_, &w_));
  name_ = root->name() ? root->name()->str() : "";
  variant_ = root->variant() ? root->variant()->str() : "";
  return DVO_OK;
}

bool Model::depth_uses_decoder() const {
  if (!hp_.dpt) return true;
  for (int k = 0; k < 4; ++k)
    if (!hp_.hook_is_encoder(k)) return true;
  return false;
}

}  // namespace dvo
