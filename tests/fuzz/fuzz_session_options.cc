// libFuzzer harness: dvo_session_options as a caller could fill them — any thread count, input
// size, pixel format, self-check and refinement flags, intrinsics at and past the edges (NaN,
// infinities, zero, negative, subnormal), caller arenas aligned, misaligned or short — then a few
// frames with resets between them, on the micro models (docs/RELIABILITY.md).
//
// Input (little endian): u8 model, i8 threads, i16 width, i16 height, u8 pixel format, u8 self_check,
// u8 pose_refine, 4 x f32 fx fy cx cy (raw bits), u8 arena mode, u8 frames, u8 reset mask (its
// high nibble x 1 is pose_symmetric: 0 the default 1, 1 the paper's head, others refused), then
// pixel bytes (repeated to fill the frames).
//   arena mode: 0 none; 1 the caller's, exact and aligned; 2 one byte short; 3 misaligned by
//   (mode >> 2) % 63 + 1 bytes; 4 a zero size with a pointer.
// Oracle:
//   - dvo_session_arena_size and dvo_session_create agree (same status; the arena reported is the
//     one a caller must give);
//   - a refusal is INVALID_ARGUMENT (BUFFER_TOO_SMALL for a short caller arena) with a message;
//   - options that are plainly right (1-2 threads, the model's size or a multiple, a known pixel
//     format, flags 0 or 1 (pose_symmetric too), intrinsics positive and finite with the principal point inside the
//     image, an aligned arena of the reported size) are accepted;
//   - an accepted session gives finite depth within [min_depth, max_depth], a finite pose, quality
//     -1 or within [0, 1], confidence within [0, 1] when the self-check is on, pose_confidence -1
//     or within [0, 1] (-1 whenever the refinement is off), for every frame,
//     and every reset restarts the stream (is_first_frame, frame_index 0).
// Plus ASan and UBSan on everything.
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "dvo/dvo.h"

#if !defined(DVO_FUZZ_MODELS_DIR)
#error "DVO_FUZZ_MODELS_DIR must name tests/fuzz/models"
#endif

namespace {

[[noreturn]] void oracle_failure(const char* what) {
  std::fprintf(stderr, "fuzz_session_options: %s (last error: %s)\n", what, dvo_last_error());
  std::abort();
}

const char* const kModels[] = {DVO_FUZZ_MODELS_DIR "/linear-cosine.dvo", DVO_FUZZ_MODELS_DIR "/linear-ad-rope.dvo",
                               DVO_FUZZ_MODELS_DIR "/dpt-ad-rope.dvo", DVO_FUZZ_MODELS_DIR "/dpte-cosine.dvo"};
constexpr int kNumModels = sizeof(kModels) / sizeof(kModels[0]);
// Bounds the work per input: frames of at most 2^16 pixels, at most 4 worker threads started.
constexpr long kMaxPixels = 1 << 16;
constexpr int kMaxThreadsRun = 4;

dvo_model* model(int index) {
  static dvo_model* models[kNumModels] = {};
  if (!models[index] && dvo_model_open_file(kModels[index], &models[index]) != DVO_OK) {
    std::fprintf(stderr, "fuzz_session_options: cannot open %s: %s\n", kModels[index], dvo_last_error());
    std::abort();
  }
  return models[index];
}

struct Reader {
  const uint8_t* p;
  std::size_t n;
  template <typename T>
  T take() {
    T v{};
    if (n >= sizeof(T)) {
      std::memcpy(&v, p, sizeof(T));
      p += sizeof(T);
      n -= sizeof(T);
    }
    return v;
  }
};

// pixel_format: the raw value (an enum holding an unknown value may not be read as the enum).
bool plainly_right(const dvo_session_options& o, int pixel_format, const dvo_model_info& info, int arena_mode) {
  const bool size_ok = (o.input_width == 0 && o.input_height == 0) ||
                       (o.input_width > 0 && o.input_height > 0 && o.input_width % info.width == 0 &&
                        o.input_height % info.height == 0 && o.input_width <= 4 * info.width &&
                        o.input_height <= 4 * info.height);
  const bool geometry = o.self_check || o.pose_refine;
  // A focal length of half to twice the width is a real camera's; never below 10 pixels.
  const float focal_lo = std::fmax(10.0f, 0.5f * info.width);
  const bool intrinsics_ok =
      !geometry || (std::isfinite(o.fx) && std::isfinite(o.fy) && o.fx >= focal_lo && o.fx <= 2.0f * info.width &&
                    o.fy >= focal_lo && o.fy <= 2.0f * info.width &&
                    o.cx >= 0 && o.cx <= info.width - 1 && o.cy >= 0 && o.cy <= info.height - 1);
  return o.num_threads >= 1 && o.num_threads <= 2 && size_ok &&
         (pixel_format == DVO_PIXEL_RGB8 || pixel_format == DVO_PIXEL_BGR8) && (o.self_check == 0 || o.self_check == 1) &&
         (o.pose_refine == 0 || o.pose_refine == 1) && (o.pose_symmetric == 0 || o.pose_symmetric == 1) && intrinsics_ok && (arena_mode == 0 || arena_mode == 1);
}

void check_frame(const dvo_frame_result& r, const dvo_model_info& info, const dvo_session_options& o) {
  const std::size_t n = std::size_t(r.depth_height) * r.depth_stride;
  for (std::size_t i = 0; i < n; ++i)
    if (!(r.depth[i] >= info.min_depth && r.depth[i] <= info.max_depth)) oracle_failure("depth not finite or out of range");
  for (float v : r.pose) if (!std::isfinite(v)) oracle_failure("pose not finite");
  for (float v : r.pose6) if (!std::isfinite(v)) oracle_failure("pose6 not finite");
  if (!(r.quality == -1.0f || (r.quality >= 0.0f && r.quality <= 1.0f))) oracle_failure("quality out of range");
  if (!(r.pose_confidence == -1.0f || (r.pose_confidence >= 0.0f && r.pose_confidence <= 1.0f)))
    oracle_failure("pose_confidence out of range");
  if (!o.pose_refine && r.pose_confidence != -1.0f) oracle_failure("a pose_confidence with the refinement off");
  if (o.self_check) {
    if (!r.confidence) oracle_failure("self-check on but no confidence map");
    for (std::size_t i = 0; i < n; ++i)
      if (!(r.confidence[i] >= 0.0f && r.confidence[i] <= 1.0f)) oracle_failure("confidence out of [0, 1]");
  } else if (r.confidence) {
    oracle_failure("a confidence map with the self-check off");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  Reader in{data, size};
  const int index = in.take<uint8_t>() % kNumModels;
  dvo_model* m = model(index);
  dvo_model_info info;
  if (dvo_model_get_info(m, &info) != DVO_OK) oracle_failure("model info refused");

  dvo_session_options o = dvo_session_default_options();
  o.num_threads = in.take<int8_t>();
  o.input_width = in.take<int16_t>();
  o.input_height = in.take<int16_t>();
  // Raw enum values, as a C caller can pass them.
  const int pixel_format = in.take<uint8_t>();
  std::memcpy(&o.pixel_format, &pixel_format, sizeof(int));
  o.self_check = static_cast<int8_t>(in.take<uint8_t>());
  o.pose_refine = static_cast<int8_t>(in.take<uint8_t>());
  o.fx = in.take<float>();
  o.fy = in.take<float>();
  o.cx = in.take<float>();
  o.cy = in.take<float>();
  const int arena_byte = in.take<uint8_t>();
  const int arena_mode = arena_byte & 3 ? arena_byte & 3 : (arena_byte & 4 ? 4 : 0);
  const int frames = 1 + in.take<uint8_t>() % 4;
  const int resets = in.take<uint8_t>();
  // The corpus before this field had the nibble 0: those inputs keep the default.
  o.pose_symmetric = (resets >> 4) ^ 1;

  dvo_arena_info arena;
  const dvo_status sized = dvo_session_arena_size(m, &o, &arena);
  std::vector<uint8_t> caller;
  if (sized == DVO_OK && arena_mode != 0) {
    const std::size_t shift = arena_mode == 3 ? (arena_byte >> 2) % 63 + 1 : 0;
    caller.resize(arena.arena_bytes + 2 * DVO_ALIGNMENT);
    const uintptr_t base = reinterpret_cast<uintptr_t>(caller.data());
    uint8_t* aligned = caller.data() + (DVO_ALIGNMENT - base % DVO_ALIGNMENT) % DVO_ALIGNMENT;
    o.arena = aligned + shift;
    o.arena_size = arena_mode == 2 ? arena.arena_bytes - 1 : arena_mode == 4 ? 0 : arena.arena_bytes;
  }
  // A session with many threads is valid but slow to start: plan it, do not run it.
  if (sized == DVO_OK && o.num_threads > kMaxThreadsRun) return 0;

  dvo_session* s = nullptr;
  const dvo_status created = dvo_session_create(m, &o, &s);
  if (created != DVO_OK) {
    if (s) oracle_failure("a refused session was returned");
    if (!*dvo_last_error()) oracle_failure("a refusal without a message");
    const bool short_arena = sized == DVO_OK && (arena_mode == 2 || arena_mode == 4);
    if (created != (short_arena ? DVO_ERROR_BUFFER_TOO_SMALL : DVO_ERROR_INVALID_ARGUMENT)) {
      if (!(sized == DVO_OK && arena_mode == 3 && created == DVO_ERROR_INVALID_ARGUMENT))
        oracle_failure("a refusal with an unexpected status");
    }
    if (sized == DVO_OK && arena_mode <= 1) oracle_failure("dvo_session_arena_size accepted what create refused");
    if (plainly_right(o, pixel_format, info, arena_mode)) oracle_failure("plainly right options were refused");
    return 0;
  }
  if (sized != DVO_OK) oracle_failure("create accepted what dvo_session_arena_size refused");
  if (arena_mode >= 2) oracle_failure("a short or misaligned caller arena was accepted");

  const int w = o.input_width ? o.input_width : info.width;
  const int h = o.input_height ? o.input_height : info.height;
  if (long(w) * h > kMaxPixels) {
    dvo_session_destroy(s);
    return 0;
  }
  std::vector<uint8_t> pixels(std::size_t(w) * h * 3, 0);
  for (std::size_t i = 0; i < pixels.size() && in.n; ++i) pixels[i] = in.p[i % in.n];
  dvo_frame_result r;
  for (int k = 0; k < frames; ++k) {
    const bool reset = (resets >> k) & 1;
    if (reset && dvo_session_reset(s) != DVO_OK) oracle_failure("reset refused");
    if (k > 0) pixels[std::size_t(k) % pixels.size()] ^= 0x5a;  // frames that differ
    const dvo_image image{pixels.data(), w, h, 3 * w};
    if (dvo_session_push_frame(s, &image, &r) != DVO_OK) oracle_failure("a good frame was refused");
    if ((k == 0 || reset) && (!r.is_first_frame || r.frame_index != 0)) oracle_failure("a reset did not restart");
    check_frame(r, info, o);
  }
  dvo_session_destroy(s);
  return 0;
}
