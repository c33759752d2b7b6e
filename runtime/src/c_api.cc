// The C boundary: handles wrap the C++ objects; nothing throws across it (allocation failures at
// open/create are caught and reported as DVO_ERROR_OUT_OF_MEMORY, with what was built freed).
#include <cstring>
#include <memory>
#include <new>

#include "dvo/dvo.h"
#include "errors.h"
#include "model.h"
#include "session.h"

struct dvo_model {
  dvo::Model impl;
};

struct dvo_session {
  dvo::Session impl;
};

namespace {

void copy_string(char* dst, std::size_t cap, const std::string& src) {
  const std::size_t n = std::min(cap - 1, src.size());
  std::memcpy(dst, src.data(), n);
  dst[n] = '\0';
}

// The last line of defence at the boundary: nothing throws across it. Open and create guard each of
// their allocating steps themselves (catch_alloc_failure, errors.h), so their messages name what
// could not be allocated; this catches what is left. DVO_CORE_NO_EXCEPTIONS builds have no
// try/catch (errors.h): there a failed allocation at open/create aborts.
template <typename F>
dvo_status guarded(F&& f) {
#if DVO_HAS_EXCEPTIONS
  try {
    return f();
  } catch (const std::bad_alloc&) {
    return dvo::fail(DVO_ERROR_OUT_OF_MEMORY, "out of memory");
  } catch (...) {
    return dvo::fail(DVO_ERROR_INTERNAL, "unexpected internal error");
  }
#else
  return f();
#endif
}

// Opens a model into a new handle; on failure everything built so far is freed (the handle owns
// the mapping, the tensor index and the packed weights).
template <typename Open>
dvo_status open_model(dvo_model** out_model, Open&& open) {
  return guarded([&] {
    std::unique_ptr<dvo_model> m;
    DVO_RETURN_IF_ERROR(dvo::catch_alloc_failure("the model handle", [&] {
      m = std::make_unique<dvo_model>();
      return DVO_OK;
    }));
    DVO_RETURN_IF_ERROR(open(m->impl));
    *out_model = m.release();
    return DVO_OK;
  });
}

}  // namespace

extern "C" {

const char* dvo_status_name(dvo_status status) {
  // Any int may arrive from C; switching on the enum itself would be undefined for an unknown one.
  switch (dvo::raw_enum_value(status)) {
    case DVO_OK: return "DVO_OK";
    case DVO_ERROR_INVALID_ARGUMENT: return "DVO_ERROR_INVALID_ARGUMENT";
    case DVO_ERROR_IO: return "DVO_ERROR_IO";
    case DVO_ERROR_INVALID_MODEL: return "DVO_ERROR_INVALID_MODEL";
    case DVO_ERROR_UNSUPPORTED: return "DVO_ERROR_UNSUPPORTED";
    case DVO_ERROR_OUT_OF_MEMORY: return "DVO_ERROR_OUT_OF_MEMORY";
    case DVO_ERROR_BUFFER_TOO_SMALL: return "DVO_ERROR_BUFFER_TOO_SMALL";
    case DVO_ERROR_INTERNAL: return "DVO_ERROR_INTERNAL";
  }
  return "DVO_STATUS_UNKNOWN";
}

const char* dvo_last_error(void) { return dvo::last_error(); }

#define DVO_STRINGIFY_(x) #x
#define DVO_STRINGIFY(x) DVO_STRINGIFY_(x)
const char* dvo_version_string(void) {
  return DVO_STRINGIFY(DVO_VERSION_MAJOR) "." DVO_STRINGIFY(DVO_VERSION_MINOR) "." DVO_STRINGIFY(DVO_VERSION_PATCH);
}

dvo_model_options dvo_model_default_options(void) {
  dvo_model_options o;
  std::memset(&o, 0, sizeof(o));
  o.kernels = DVO_KERNELS_AUTO;
  return o;
}

dvo_status dvo_model_open_file(const char* path, dvo_model** out_model) {
  return dvo_model_open_file_ex(path, nullptr, out_model);
}

dvo_status dvo_model_open_memory(const void* data, size_t size, dvo_model** out_model) {
  return dvo_model_open_memory_ex(data, size, nullptr, out_model);
}

dvo_status dvo_model_open_file_ex(const char* path, const dvo_model_options* options, dvo_model** out_model) {
  const dvo_model_options o = options ? *options : dvo_model_default_options();
  if (!out_model) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "out_model is null");
  *out_model = nullptr;
  if (!path) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "path is null");
  return open_model(out_model, [&](dvo::Model& m) { return m.open_file(path, o); });
}

dvo_status dvo_model_open_memory_ex(const void* data, size_t size, const dvo_model_options* options,
                                    dvo_model** out_model) {
  const dvo_model_options o = options ? *options : dvo_model_default_options();
  if (!out_model) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "out_model is null");
  *out_model = nullptr;
  return open_model(out_model, [&](dvo::Model& m) { return m.open_memory(data, size, o); });
}

void dvo_model_close(dvo_model* model) { delete model; }

dvo_status dvo_model_get_info(const dvo_model* model, dvo_model_info* out) {
  if (!model) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "model is null");
  if (!out) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "out_info is null");
  const dvo::HParams& h = model->impl.hparams();
  std::memset(out, 0, sizeof(*out));
  out->format_version_major = model->impl.file().preamble().version_major;
  out->format_version_minor = model->impl.file().preamble().version_minor;
  out->width = h.img_width;
  out->height = h.img_height;
  out->patch_size = h.patch_size;
  out->enc_dim = h.enc_dim;
  out->enc_depth = h.enc_depth;
  out->enc_heads = h.enc_heads;
  out->dec_dim = h.dec_dim;
  out->dec_depth = h.dec_depth;
  out->dec_heads = h.dec_heads;
  out->rope = h.rope;
  out->dpt = h.dpt;
  out->adapter_dim = h.adapter_dim;
  out->min_depth = h.min_depth;
  out->max_depth = h.max_depth;
  out->weight_bytes = model->impl.file().weight_bytes();
  out->num_tensors = static_cast<int>(model->impl.file().tensors().size());
  copy_string(out->name, sizeof(out->name), model->impl.name());
  copy_string(out->variant, sizeof(out->variant), model->impl.variant());
  copy_string(out->kernels, sizeof(out->kernels), dvo::kernels::family_name(model->impl.family()));
  out->layers_packed_at_load = model->impl.packed().layers;
  out->packed_bytes = model->impl.packed().bytes;
  out->load_ms = model->impl.load_ms();
  out->enc_mlp_dim = h.enc_mlp_dim;
  out->dec_mlp_dim = h.dec_mlp_dim;
  out->pose_hidden_dim = h.pose_hidden_dim;
  if (h.dpt) {
    for (int k = 0; k < 4; ++k) {
      out->dpt_hooks[k] = h.dpt_hooks[k];
      out->dpt_layer_dims[k] = h.dpt_layer_dims[k];
    }
    out->dpt_feature_dim = h.dpt_feature_dim;
    out->dpt_last_dim = h.dpt_last_dim;
  }
  return DVO_OK;
}

dvo_session_options dvo_session_default_options(void) {
  dvo_session_options o;
  std::memset(&o, 0, sizeof(o));
  o.num_threads = 2;
  o.pixel_format = DVO_PIXEL_RGB8;
  o.self_check = 0;
  o.pose_refine = 0;
  o.pose_symmetric = 1;
  o.fx = o.fy = o.cx = o.cy = 0.0f;
  return o;
}

dvo_status dvo_session_arena_size(const dvo_model* model, const dvo_session_options* options,
                                  dvo_arena_info* out) {
  if (!model) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "model is null");
  if (!out) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "out_info is null");
  const dvo_session_options o = options ? *options : dvo_session_default_options();
  return guarded([&] {
    dvo::MemoryPlan plan;
    DVO_RETURN_IF_ERROR(dvo::Session::plan(model->impl, o, &plan));
    out->arena_bytes = plan.arena_bytes();
    out->lower_bound_bytes = plan.lower_bound_bytes();
    out->persistent_bytes = plan.persistent_bytes();
    out->num_buffers = plan.num_buffers();
    return DVO_OK;
  });
}

dvo_status dvo_session_create(const dvo_model* model, const dvo_session_options* options,
                              dvo_session** out_session) {
  if (!out_session) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "out_session is null");
  *out_session = nullptr;
  if (!model) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "model is null");
  const dvo_session_options o = options ? *options : dvo_session_default_options();
  return guarded([&] {
    // On failure the handle's destructor joins the workers already started and frees the arena.
    std::unique_ptr<dvo_session> s;
    DVO_RETURN_IF_ERROR(dvo::catch_alloc_failure("the session handle", [&] {
      s = std::make_unique<dvo_session>();
      return DVO_OK;
    }));
    DVO_RETURN_IF_ERROR(s->impl.init(model->impl, o));
    *out_session = s.release();
    return DVO_OK;
  });
}

void dvo_session_destroy(dvo_session* session) { delete session; }

dvo_status dvo_session_reset(dvo_session* session) {
  if (!session) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "session is null");
  session->impl.reset();
  return DVO_OK;
}

dvo_status dvo_session_push_frame(dvo_session* session, const dvo_image* image, dvo_frame_result* out) {
  if (!session) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "session is null");
  if (!image) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "image is null");
  if (!out) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "out_result is null");
  return session->impl.push_frame(*image, out);
}

dvo_status dvo_session_get_stats(const dvo_session* session, dvo_session_stats* out) {
  if (!session) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "session is null");
  if (!out) return dvo::fail(DVO_ERROR_INVALID_ARGUMENT, "out_stats is null");
  session->impl.stats(out);
  return DVO_OK;
}

}  // extern "C"
