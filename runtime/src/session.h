// One video stream on one model: the arena (planned once, exactly sized), the thread pool, the
// token cache (this and the previous frame's encoder tokens and decoder embeddings, ping-pong),
// and the frame program that runs the stages. push_frame allocates nothing.
#pragma once

#include <memory>

#include "dvo/dvo.h"
#include "memory_plan.h"
#include "model.h"
#include "stages/stages.h"
#include "thread_pool.h"

namespace dvo {

class Session {
 public:
  // Validates options and computes the plan: what dvo_session_arena_size reports.
  static dvo_status plan(const Model& model, const dvo_session_options& options, MemoryPlan* out);

  ~Session();
  dvo_status init(const Model& model, const dvo_session_options& options);
  dvo_status push_frame(const dvo_image& image, dvo_frame_result* result);
  void reset();
  void stats(dvo_session_stats* out) const;

 private:
  struct Persistent {
    ops::Mat enc_tokens[2];
    ops::Mat dec_embed[2];
    Buffer depth, pose;
    Buffer pose_T;  // the frame's T_prev_cur, [R | t] 3x4 double: the head's, then refined
    Buffer pose_reverse;  // pose_symmetric: the head on the reversed pair (the pose buffer's layout)
    Buffer refine_velocity, refine_confidence;  // pose_refine: the previous refined T; the frame's confidence
    Buffer kernel_scratch;  // num_threads slices of kernel_scratch_bytes
    ops::RopeTables enc_rope, dec_rope;
    // Grey copies of this and the previous frame, ping-pong with the token cache (self_check or
    // pose_refine).
    Buffer grey[2];
    // Self-check (options.self_check): the previous depth, the confidence map and the frame's score.
    Buffer sc_prev_depth, sc_confidence, sc_score;
  };

  static dvo_status check_options(const Model& model, const dvo_session_options& o);
  // self_check, pose_refine and the intrinsics they need.
  static dvo_status check_geometry_options(const Model& model, const dvo_session_options& o);
  void declare_persistent(MemoryPlan* plan, int num_threads);
  // declare_persistent, then the frame program in planning mode, then placement.
  dvo_status plan_into(MemoryPlan* plan, int num_threads);
  // The frame program, for planning and for running (exec_context.h).
  void run_program(ExecContext& ctx);
  // The pose head's raw output -> pose_T (the identity on a stream's first frame).
  void pose_to_matrix(ExecContext& ctx);
  // The reason a frame was refused after it ran (ExecContext::consistent() false).
  dvo_status frame_diverged(const ExecContext& ctx) const;
  void fill_rope_tables();

  const Model* model_ = nullptr;
  dvo_session_options options_{};
  int input_w_ = 0, input_h_ = 0;
  std::size_t kernel_scratch_bytes_ = 0;
  MemoryPlan plan_;
  Persistent p_;
  std::unique_ptr<ThreadPool> pool_;
  uint8_t* arena_ = nullptr;
  bool owns_arena_ = false;

  // Per-frame inputs of run_program.
  stages::ImageInput image_;
  int cur_ = 0;         // which half of the ping-pong cache holds this frame
  bool first_ = true;   // no previous frame yet

  uint64_t frames_ = 0, stream_frames_ = 0, encoder_runs_ = 0;
  double stage_ms_[6] = {0, 0, 0, 0, 0, 0};
};

}  // namespace dvo
