#include "session.h"

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>

#include "errors.h"
#include "trace_markers.h"

namespace dvo {
namespace {

constexpr int kMaxThreads = 64;
constexpr int kMaxInputSide = 16384;

enum Stage { kPreprocess, kEncoder, kDecoder, kDepthHead, kPoseHead, kPoseRefine };

void (*const kStageMarkers[])(void) = {dvo_trace_stage_preprocess, dvo_trace_stage_encoder,
                                       dvo_trace_stage_decoder,    dvo_trace_stage_depth_head,
                                       dvo_trace_stage_pose_head,  dvo_trace_stage_pose_refine};

// Times one stage into its slot and marks its start and end for an instruction-stream profiler.
class StageTimer {
 public:
  StageTimer(bool enabled, double* slot, Stage stage) : enabled_(enabled), slot_(slot) {
    if (!enabled_) return;
    kStageMarkers[stage]();
    start_ = std::chrono::steady_clock::now();
  }
  ~StageTimer() {
    if (!enabled_) return;
    *slot_ = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start_).count();
    dvo_trace_stage_other();
  }

 private:
  bool enabled_;
  double* slot_;
  std::chrono::steady_clock::time_point start_;
};

// [R | t] (3x4 row-major, double) of scaled axis-angle and translation (Rodrigues).
void pose_matrix_3x4(const float pose6[6], double out[12]) {
  double R[9];
  kernels::ref::axis_angle_to_rotation(pose6[0], pose6[1], pose6[2], R);
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) out[4 * i + j] = R[3 * i + j];
    out[4 * i + 3] = pose6[3 + i];
  }
}

// The result's two spellings of one T_prev_cur ([R | t] 3x4 row-major, double): the 4x4 matrix and
// its axis-angle + translation.
void write_pose(const double T[12], dvo_frame_result* r) {
  for (int i = 0; i < 12; ++i) r->pose[i] = static_cast<float>(T[i]);
  r->pose[12] = r->pose[13] = r->pose[14] = 0.0f;
  r->pose[15] = 1.0f;
  double w[3];
  kernels::ref::matrix_to_axis_angle(T, w);
  for (int i = 0; i < 3; ++i) {
    r->pose6[i] = static_cast<float>(w[i]);
    r->pose6[3 + i] = static_cast<float>(T[4 * i + 3]);
  }
}

// The pose head's raw output in radians and model units.
void scaled_pose6(const float* raw, const HParams& hp, float pose6[6]) {
  for (int i = 0; i < 3; ++i) {
    pose6[i] = hp.pose_rot_scale * raw[i];
    pose6[3 + i] = hp.pose_trans_scale * raw[3 + i];
  }
}

}  // namespace

dvo_status Session::check_options(const Model& model, const dvo_session_options& o) {
  (void)model;
  if (o.num_threads < 1 || o.num_threads > kMaxThreads)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "num_threads = %d, must be in [1, %d]", o.num_threads, kMaxThreads);
  if ((o.input_width == 0) != (o.input_height == 0))
    return fail(DVO_ERROR_INVALID_ARGUMENT,
                "input_width = %d, input_height = %d: both 0 (the model's size) or both set", o.input_width,
                o.input_height);
  if (o.input_width < 0 || o.input_width > kMaxInputSide)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "input_width = %d is outside [1, %d] (0: the model's size)",
                o.input_width, kMaxInputSide);
  if (o.input_height < 0 || o.input_height > kMaxInputSide)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "input_height = %d is outside [1, %d] (0: the model's size)",
                o.input_height, kMaxInputSide);
  const int pixel_format = raw_enum_value(o.pixel_format);
  if (pixel_format != DVO_PIXEL_RGB8 && pixel_format != DVO_PIXEL_BGR8)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "pixel_format = %d is not a dvo_pixel_format (RGB8 = 0, BGR8 = 1)",
                pixel_format);
  if (o.arena && reinterpret_cast<uintptr_t>(o.arena) % DVO_ALIGNMENT != 0)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "arena must be %d-byte aligned (address %% %d = %u)", DVO_ALIGNMENT,
                DVO_ALIGNMENT, static_cast<unsigned>(reinterpret_cast<uintptr_t>(o.arena) % DVO_ALIGNMENT));
  if (!o.arena && o.arena_size != 0)
    return fail(DVO_ERROR_INVALID_ARGUMENT,
                "arena_size = %zu but arena is null: pass the memory, or leave both 0 for a session-owned arena",
                o.arena_size);
  return DVO_OK;
}

// The intrinsics are read only when self_check or pose_refine is on. They are the pinhole camera at
// the model's resolution W x H, pixel centres at integer coordinates, so the image spans
// [-0.5, W - 0.5] x [-0.5, H - 0.5]. Refused is what no camera whose frames are resized to the
// model's resolution can have: a value that is not finite, a focal length that is not positive or
// outside [W / 100, 1000 W] (fy: H), i.e. a field of view above 178.9 degrees or below 0.06, and a
// principal point outside the image.
dvo_status Session::check_geometry_options(const Model& model, const dvo_session_options& o) {
  if (o.self_check != 0 && o.self_check != 1)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "self_check = %d, must be 0 (off) or 1", o.self_check);
  if (o.pose_refine != 0 && o.pose_refine != 1)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "pose_refine = %d, must be 0 (off) or 1", o.pose_refine);
  if (o.pose_symmetric != 0 && o.pose_symmetric != 1)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "pose_symmetric = %d, must be 0 (the paper's head) or 1", o.pose_symmetric);
  if (!o.self_check && !o.pose_refine) return DVO_OK;
  const char* who = o.self_check ? "self_check" : "pose_refine";
  const HParams& hp = model.hparams();
  const struct {
    const char* name;
    float value;
  } k[4] = {{"fx", o.fx}, {"fy", o.fy}, {"cx", o.cx}, {"cy", o.cy}};
  for (const auto& f : k)
    if (!std::isfinite(f.value))
      return fail(DVO_ERROR_INVALID_ARGUMENT, "%s = 1: the intrinsic %s = %g is not finite", who, f.name,
                  static_cast<double>(f.value));
  if (o.fx == 0 || o.fy == 0)
    return fail(DVO_ERROR_INVALID_ARGUMENT,
                "%s = 1 needs the camera intrinsics: set fx, fy, cx, cy (pixels at the model's resolution; "
                "0 = unknown, it cannot run)",
                who);
  for (int axis = 0; axis < 2; ++axis) {
    const char* name = axis == 0 ? "fx" : "fy";
    const float f = axis == 0 ? o.fx : o.fy;
    const int side = axis == 0 ? hp.img_width : hp.img_height;
    const float lo = static_cast<float>(side) / 100, hi = static_cast<float>(side) * 1000;
    if (!(f >= lo && f <= hi))
      return fail(DVO_ERROR_INVALID_ARGUMENT,
                  "%s = 1: the intrinsic %s = %g pixels is outside [%g, %g], %s / 100 to 1000 %s at the model's "
                  "%dx%d (intrinsics are in pixels at the model's resolution)",
                  who, name, static_cast<double>(f), static_cast<double>(lo), static_cast<double>(hi),
                  axis == 0 ? "W" : "H", axis == 0 ? "W" : "H",
                  hp.img_width, hp.img_height);
  }
  for (int axis = 0; axis < 2; ++axis) {
    const char* name = axis == 0 ? "cx" : "cy";
    const float c = axis == 0 ? o.cx : o.cy;
    const int side = axis == 0 ? hp.img_width : hp.img_height;
    if (!(c >= -0.5f && c <= side - 0.5f))
      return fail(DVO_ERROR_INVALID_ARGUMENT,
                  "%s = 1: the principal point's %s = %g lies outside the image, [-0.5, %g] at the model's %dx%d "
                  "(pixel centres at integer coordinates)",
                  who, name, static_cast<double>(c), side - 0.5, hp.img_width, hp.img_height);
  }
  return DVO_OK;
}

void Session::declare_persistent(MemoryPlan* plan, int num_threads) {
  const HParams& hp = model_->hparams();
  const int n = hp.num_patches();
  auto mat = [&](int cols, const char* name) {
    return ops::Mat{plan->add_persistent(std::size_t(n) * cols * sizeof(float), name), n, cols, cols, 0};
  };
  p_.enc_tokens[0] = mat(hp.enc_dim, "cache.enc_tokens.0");
  p_.enc_tokens[1] = mat(hp.enc_dim, "cache.enc_tokens.1");
  if (model_->depth_uses_decoder()) {
    p_.dec_embed[0] = mat(hp.dec_dim, "cache.dec_embed.0");
    p_.dec_embed[1] = mat(hp.dec_dim, "cache.dec_embed.1");
  }
  p_.depth = plan->add_persistent(std::size_t(hp.img_height) * hp.img_width * sizeof(float), "out.depth");
  p_.pose = plan->add_persistent((8 + std::size_t(hp.pose_hidden_dim)) * sizeof(float), "out.pose");
  p_.pose_T = plan->add_persistent(12 * sizeof(double), "out.pose_T");
  if (options_.pose_symmetric)
    p_.pose_reverse = plan->add_persistent((8 + std::size_t(hp.pose_hidden_dim)) * sizeof(float), "pose.reverse");
  if (options_.pose_refine) {
    p_.refine_velocity = plan->add_persistent(13 * sizeof(double), "refine.velocity");
    p_.refine_confidence = plan->add_persistent(sizeof(float), "out.pose_confidence");
  }
  kernel_scratch_bytes_ = align_up(model_->packed().max_scratch_bytes);
  p_.kernel_scratch = kernel_scratch_bytes_ == 0
                          ? Buffer{}
                          : plan->add_persistent(kernel_scratch_bytes_ * std::size_t(num_threads), "kernel.scratch");
  if (hp.rope) {
    const int max_pos = std::max(hp.grid_h(), hp.grid_w());
    const Buffer pos_y = plan->add_persistent(std::size_t(n) * sizeof(int32_t), "rope.pos_y");
    const Buffer pos_x = plan->add_persistent(std::size_t(n) * sizeof(int32_t), "rope.pos_x");
    auto tables = [&](int head_dim, const char* cos_name, const char* sin_name) {
      ops::RopeTables t;
      t.pos_y = pos_y;
      t.pos_x = pos_x;
      t.head_dim = head_dim;
      t.cos = plan->add_persistent(std::size_t(max_pos) * (head_dim / 4) * sizeof(float), cos_name);
      t.sin = plan->add_persistent(std::size_t(max_pos) * (head_dim / 4) * sizeof(float), sin_name);
      return t;
    };
    p_.enc_rope = tables(hp.enc_head_dim(), "rope.enc_cos", "rope.enc_sin");
    p_.dec_rope = tables(hp.dec_head_dim(), "rope.dec_cos", "rope.dec_sin");
  }
  const std::size_t map_bytes = std::size_t(hp.img_height) * hp.img_width * sizeof(float);
  if (options_.self_check || options_.pose_refine) {
    p_.grey[0] = plan->add_persistent(map_bytes, "frame.grey.0");
    p_.grey[1] = plan->add_persistent(map_bytes, "frame.grey.1");
  }
  if (options_.self_check) {
    p_.sc_prev_depth = plan->add_persistent(map_bytes, "selfcheck.prev_depth");
    p_.sc_confidence = plan->add_persistent(map_bytes, "out.confidence");
    p_.sc_score = plan->add_persistent(8 * sizeof(float), "out.quality");
  }
}

void Session::run_program(ExecContext& ctx) {
  const HParams& hp = model_->hparams();
  const int n = hp.num_patches();
  const bool running = !ctx.planning();
  const int prev = first_ ? cur_ : 1 - cur_;
  const ops::RopeTables* enc_rope = hp.rope ? &p_.enc_rope : nullptr;
  const ops::RopeTables* dec_rope = hp.rope ? &p_.dec_rope : nullptr;
  stages::Hooks hooks;
  ctx.set_kernel_scratch(p_.kernel_scratch, kernel_scratch_bytes_);
  ctx.set_float_ops(&model_->float_ops());
  if (running) dvo_trace_stage_other();

  const ops::Mat patches = ops::new_mat(ctx, n, hp.patch_values(), "input.patches");
  {
    StageTimer t(running, &stage_ms_[kPreprocess], kPreprocess);
    stages::preprocess(ctx, *model_, image_, patches);
  }
  {
    StageTimer t(running, &stage_ms_[kEncoder], kEncoder);
    stages::encoder(ctx, *model_, enc_rope, patches, p_.enc_tokens[cur_], &hooks);
    if (running) ++encoder_runs_;
  }
  ops::Mat dec_tokens;
  if (model_->depth_uses_decoder()) {
    StageTimer t(running, &stage_ms_[kDecoder], kDecoder);
    stages::decoder_embed(ctx, *model_, p_.enc_tokens[cur_], p_.dec_embed[cur_]);
    dec_tokens = ops::new_mat(ctx, n, hp.dec_dim, "dec.tokens");
    ops::copy(ctx, p_.dec_embed[cur_], dec_tokens);
    stages::decoder(ctx, *model_, dec_rope, dec_tokens, p_.dec_embed[prev], &hooks);
  } else if (running) {
    stage_ms_[kDecoder] = 0;
  }
  {
    StageTimer t(running, &stage_ms_[kDepthHead], kDepthHead);
    if (hp.dpt)
      stages::dpt_depth_head(ctx, *model_, hooks, p_.depth);
    else
      stages::linear_depth_head(ctx, *model_, dec_tokens, p_.depth);
  }
  {
    // Runs on the first frame too (against itself) so every frame executes the planned program;
    // its result is replaced by the identity there.
    StageTimer t(running, &stage_ms_[kPoseHead], kPoseHead);
    stages::pose_head(ctx, *model_, p_.enc_tokens[prev], p_.enc_tokens[cur_], p_.pose);
    if (options_.pose_symmetric)
      stages::pose_head(ctx, *model_, p_.enc_tokens[cur_], p_.enc_tokens[prev], p_.pose_reverse);
    pose_to_matrix(ctx);
  }
  const float intrinsics[4] = {options_.fx, options_.fy, options_.cx, options_.cy};
  if (options_.self_check || options_.pose_refine) stages::grey_frame(ctx, *model_, image_, p_.grey[cur_]);
  if (running) stage_ms_[kPoseRefine] = 0;
  if (options_.pose_refine) {
    StageTimer t(running && !first_, &stage_ms_[kPoseRefine], kPoseRefine);
    stages::pose_refine(ctx, *model_, intrinsics, !first_, p_.grey[cur_], p_.grey[prev], p_.depth, p_.pose_T,
                        p_.refine_velocity, p_.refine_confidence);
  }
  if (options_.self_check)
    stages::self_check(ctx, *model_, intrinsics, !first_, p_.depth, p_.pose_T, p_.grey[cur_], p_.grey[prev],
                       p_.sc_prev_depth, p_.sc_confidence, p_.sc_score);
  if (running) dvo_trace_stage_none();
}

void Session::pose_to_matrix(ExecContext& ctx) {
  const HParams& hp = model_->hparams();
  const bool symmetric = options_.pose_symmetric;
  // Planning needs a buffer id for the reverse's slot even when it is not used.
  ctx.op({p_.pose, p_.pose_T, symmetric ? p_.pose_reverse : p_.pose}, [&] {
    double* T = ctx.as<double>(p_.pose_T);
    if (first_) {  // no previous frame: the identity
      for (int i = 0; i < 12; ++i) T[i] = (i % 5 == 0) ? 1.0 : 0.0;
      return;
    }
    float pose6[6];
    scaled_pose6(ctx.f32(p_.pose), hp, pose6);
    if (symmetric) {  // (forward - reverse) / 2: exactly 0 for a frame and itself, negated by a swap
      float reverse[6];
      scaled_pose6(ctx.f32(p_.pose_reverse), hp, reverse);
      for (int i = 0; i < 6; ++i) pose6[i] = 0.5f * (pose6[i] - reverse[i]);
    }
    pose_matrix_3x4(pose6, T);
  });
}

dvo_status Session::plan(const Model& model, const dvo_session_options& options, MemoryPlan* out) {
  DVO_RETURN_IF_ERROR(check_options(model, options));
  DVO_RETURN_IF_ERROR(check_geometry_options(model, options));
  Session s;
  s.model_ = &model;
  s.options_ = options;
  return s.plan_into(out, options.num_threads);
}

dvo_status Session::plan_into(MemoryPlan* plan, int num_threads) {
  // The plan's entries and placement are standard containers: a failed allocation throws and is
  // returned as OUT_OF_MEMORY (the plan is freed with its owner).
  return catch_alloc_failure("the memory plan (buffer table, op lifetimes, placement)", [&] {
    declare_persistent(plan, num_threads);
    ExecContext ctx(plan, num_threads);
    run_program(ctx);
    if (!plan->ok()) return fail(DVO_ERROR_INVALID_MODEL, "%s", plan->error().c_str());
    plan->finalize();
    return DVO_OK;
  });
}

Session::~Session() {
  pool_.reset();
  if (owns_arena_) std::free(arena_);
}

dvo_status Session::init(const Model& model, const dvo_session_options& options) {
  DVO_RETURN_IF_ERROR(check_options(model, options));
  DVO_RETURN_IF_ERROR(check_geometry_options(model, options));
  model_ = &model;
  options_ = options;
  const HParams& hp = model.hparams();
  input_w_ = options.input_width ? options.input_width : hp.img_width;
  input_h_ = options.input_height ? options.input_height : hp.img_height;

  DVO_RETURN_IF_ERROR(plan_into(&plan_, options.num_threads));

  const std::size_t bytes = plan_.arena_bytes();
  if (options.arena) {
    if (options.arena_size < bytes)
      return fail(DVO_ERROR_BUFFER_TOO_SMALL,
                  "arena_size = %zu bytes is below the %zu this session needs (dvo_session_arena_size)",
                  options.arena_size, bytes);
    arena_ = static_cast<uint8_t*>(options.arena);
  } else {
    arena_ = static_cast<uint8_t*>(std::aligned_alloc(DVO_ALIGNMENT, align_up(std::max<std::size_t>(bytes, 1))));
    if (!arena_) return fail(DVO_ERROR_OUT_OF_MEMORY, "out of memory: cannot allocate the %zu-byte arena", bytes);
    owns_arena_ = true;
  }
  // Last: a worker that cannot start fails the creation with the workers before it joined, and the
  // destructor frees the arena.
  DVO_RETURN_IF_ERROR(ThreadPool::create(options.num_threads, &pool_));
  fill_rope_tables();
  reset();
  return DVO_OK;
}

void Session::fill_rope_tables() {
  const HParams& hp = model_->hparams();
  if (!hp.rope) return;
  ExecContext ctx(&plan_, arena_, pool_.get());
  int32_t* py = ctx.as<int32_t>(p_.enc_rope.pos_y);
  int32_t* px = ctx.as<int32_t>(p_.enc_rope.pos_x);
  for (int t = 0; t < hp.num_patches(); ++t) {
    py[t] = t / hp.grid_w();
    px[t] = t % hp.grid_w();
  }
  const int max_pos = std::max(hp.grid_h(), hp.grid_w());
  for (const ops::RopeTables* r : {&p_.enc_rope, &p_.dec_rope})
    kernels::ref::rope2d_tables(r->head_dim, max_pos, hp.rope_base, hp.rope_f0, ctx.f32(r->cos), ctx.f32(r->sin));
}

void Session::reset() {
  first_ = true;
  cur_ = 0;
  stream_frames_ = 0;
}

dvo_status Session::push_frame(const dvo_image& image, dvo_frame_result* result) {
  // Every check comes before any state changes: a refused frame leaves the stream as it was.
  if (!result) return fail(DVO_ERROR_INVALID_ARGUMENT, "result is null");
  if (!image.data) return fail(DVO_ERROR_INVALID_ARGUMENT, "image data is null");
  if (image.width != input_w_ || image.height != input_h_)
    return fail(DVO_ERROR_INVALID_ARGUMENT,
                "frame is %dx%d but this session takes %dx%d frames (set input_width/input_height at creation)",
                image.width, image.height, input_w_, input_h_);
  if (image.stride_bytes < 3 * image.width)
    return fail(DVO_ERROR_INVALID_ARGUMENT, "stride_bytes = %d is below 3 * width = %d", image.stride_bytes,
                3 * image.width);

  image_.data = image.data;
  image_.width = image.width;
  image_.height = image.height;
  image_.stride = image.stride_bytes;
  image_.bgr = options_.pixel_format == DVO_PIXEL_BGR8;

  ExecContext ctx(&plan_, arena_, pool_.get());
  run_program(ctx);
  if (!ctx.consistent()) return frame_diverged(ctx);

  const HParams& hp = model_->hparams();
  std::memset(result, 0, sizeof(*result));
  result->depth = ctx.f32(p_.depth);
  result->depth_width = hp.img_width;
  result->depth_height = hp.img_height;
  result->depth_stride = hp.img_width;
  result->is_first_frame = first_ ? 1 : 0;
  result->frame_index = stream_frames_;
  result->quality = -1.0f;
  result->confidence = nullptr;
  if (options_.self_check) {
    result->quality = ctx.f32(p_.sc_score)[0];
    result->confidence = ctx.f32(p_.sc_confidence);
  }
  result->pose_confidence = options_.pose_refine ? ctx.f32(p_.refine_confidence)[0] : -1.0f;
  // One path for the pose: the frame's matrix (the head's, refined when pose_refine is on; the
  // identity on a stream's first frame), whatever produced it.
  write_pose(ctx.as<double>(p_.pose_T), result);

  ++frames_;
  ++stream_frames_;
  first_ = false;
  cur_ = 1 - cur_;
  return DVO_OK;
}

dvo_status Session::frame_diverged(const ExecContext& ctx) const {
  const int id = ctx.undeclared_buffer();
  if (id >= 0)
    return fail(DVO_ERROR_INTERNAL, "an op touched the buffer '%s' without declaring it: the frame is refused",
                plan_.entries()[static_cast<std::size_t>(id)].name);
  return fail(DVO_ERROR_INTERNAL, "frame program diverged from its plan");
}

void Session::stats(dvo_session_stats* out) const {
  std::memset(out, 0, sizeof(*out));
  out->frames = frames_;
  out->encoder_runs = encoder_runs_;
  out->arena_bytes = plan_.arena_bytes();
  out->lower_bound_bytes = plan_.lower_bound_bytes();
  out->num_threads = pool_ ? pool_->size() : 0;
  out->last_preprocess_ms = stage_ms_[kPreprocess];
  out->last_encoder_ms = stage_ms_[kEncoder];
  out->last_decoder_ms = stage_ms_[kDecoder];
  out->last_depth_head_ms = stage_ms_[kDepthHead];
  out->last_pose_head_ms = stage_ms_[kPoseHead];
  out->last_pose_refine_ms = stage_ms_[kPoseRefine];
}

}  // namespace dvo
