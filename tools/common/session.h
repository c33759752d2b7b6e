// A model and one session on it, opened the way every tool opens them: the kernel family, the
// thread count, the frames' size and pixel format, and for the self-check and the pose refinement
// the camera intrinsics scaled to the model's resolution. Failures are reported on stderr as
// "PROGRAM: WHAT failed: <dvo_last_error()> (<status>)".
#pragma once

#include <string>

#include "common/intrinsics.h"
#include "dvo/dvo.h"

namespace dvo::tools {

// Reports a failed runtime call (see above); true when `status` is DVO_OK.
bool check_status(const char* program, dvo_status status, const char* what);

struct SessionSettings {
  int threads = 2;
  int input_width = 0, input_height = 0;  // the frames' size; 0: the model's
  dvo_pixel_format pixel_format = DVO_PIXEL_RGB8;
  bool self_check = false, pose_refine = false;
  // false: the paper's pose head alone (dvo_session_options.pose_symmetric = 0)
  bool pose_symmetric = true;
  // Of the input frames; both options above need them. Given without a resolution, they are
  // taken to be at the frames' size.
  Intrinsics intrinsics;
  // How this tool is given intrinsics, appended to the error when they are missing, e.g.
  // " (--intrinsics FILE)".
  std::string intrinsics_hint;
  // Where the intrinsics came from, for check_intrinsics' messages ("FILE: line 1", "--fx ...").
  std::string intrinsics_source = "the intrinsics";
};

class ModelSession {
 public:
  explicit ModelSession(const char* program) : program_(program) {}
  ~ModelSession();
  ModelSession(const ModelSession&) = delete;
  ModelSession& operator=(const ModelSession&) = delete;

  bool open_model(const std::string& path, dvo_kernels kernels = DVO_KERNELS_AUTO);
  // After open_model: the options from `settings`, the arena they need, then the session.
  bool start_session(const SessionSettings& settings);

  dvo_session* session() const { return session_; }
  const dvo_model_info& info() const { return info_; }
  const dvo_session_options& options() const { return options_; }
  const dvo_arena_info& arena() const { return arena_; }
  // The intrinsics the session got (at the model's resolution); unset unless the self-check or
  // the pose refinement is on.
  const Intrinsics& model_intrinsics() const { return model_intrinsics_; }

 private:
  bool set_intrinsics(const SessionSettings& settings);

  const char* program_;
  dvo_model* model_ = nullptr;
  dvo_session* session_ = nullptr;
  dvo_model_info info_{};
  dvo_session_options options_{};
  dvo_arena_info arena_{};
  Intrinsics model_intrinsics_;
};

}  // namespace dvo::tools
