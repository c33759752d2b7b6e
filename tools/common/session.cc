#include "common/session.h"

#include <cstdio>

namespace dvo::tools {

bool check_status(const char* program, dvo_status status, const char* what) {
  if (status == DVO_OK) return true;
  std::fprintf(stderr, "%s: %s failed: %s (%s)\n", program, what, dvo_last_error(), dvo_status_name(status));
  return false;
}

ModelSession::~ModelSession() {
  dvo_session_destroy(session_);
  dvo_model_close(model_);
}

bool ModelSession::open_model(const std::string& path, dvo_kernels kernels) {
  dvo_model_options o = dvo_model_default_options();
  o.kernels = kernels;
  if (!check_status(program_, dvo_model_open_file_ex(path.c_str(), &o, &model_), "opening the model")) return false;
  dvo_model_get_info(model_, &info_);
  return true;
}

bool ModelSession::set_intrinsics(const SessionSettings& s) {
  if (!s.self_check && !s.pose_refine) return true;
  if (!s.intrinsics.valid()) {
    std::fprintf(stderr, "%s: %s needs the camera intrinsics%s\n", program_,
                 s.self_check ? "--self-check" : "--pose-refine", s.intrinsics_hint.c_str());
    return false;
  }
  const int fw = s.input_width > 0 ? s.input_width : info_.width, fh = s.input_height > 0 ? s.input_height : info_.height;
  std::string error;
  if (!intrinsics_for_model(s.intrinsics, fw, fh, info_.width, info_.height, s.intrinsics_source, &model_intrinsics_,
                            &error)) {
    std::fprintf(stderr, "%s: %s\n", program_, error.c_str());
    return false;
  }
  options_.self_check = s.self_check ? 1 : 0;
  options_.pose_refine = s.pose_refine ? 1 : 0;
  options_.fx = static_cast<float>(model_intrinsics_.fx);
  options_.fy = static_cast<float>(model_intrinsics_.fy);
  options_.cx = static_cast<float>(model_intrinsics_.cx);
  options_.cy = static_cast<float>(model_intrinsics_.cy);
  return true;
}

bool ModelSession::start_session(const SessionSettings& s) {
  options_ = dvo_session_default_options();
  options_.num_threads = s.threads;
  options_.input_width = s.input_width;
  options_.input_height = s.input_height;
  options_.pixel_format = s.pixel_format;
  options_.pose_symmetric = s.pose_symmetric ? 1 : 0;
  if (!set_intrinsics(s)) return false;
  if (!check_status(program_, dvo_session_arena_size(model_, &options_, &arena_), "sizing the arena")) return false;
  return check_status(program_, dvo_session_create(model_, &options_, &session_), "creating the session");
}

}  // namespace dvo::tools
