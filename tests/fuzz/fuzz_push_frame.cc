// libFuzzer harness: dvo_session_push_frame with fuzzed image sizes, strides, pixel formats and
// contents on micro and golden models (docs/RELIABILITY.md). Threads: 1.
//
// Input: u8 model index, u16 width, u16 height, u8 (pad << 1 | bgr), u8 frames, u8 flags, then
// pixel bytes (repeated to fill the image; zeros when there are none). The session's input size
// is width x height (0 = the model's own); each of `frames` frames pushes the image, shifted by one
// byte per frame. Flags: 1 reset before the last frame, 2 offer a frame of another size first,
// 4 a stride one byte short, 8 the photometric pose refinement on.
// Oracle: a refused frame must be refused with INVALID_ARGUMENT (and change nothing: the next
// good frame's output equals that of a stream where it was never offered); an accepted frame must
// give finite depth within [min_depth, max_depth] and a finite pose. Plus ASan and UBSan.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "dvo/dvo.h"

#if !defined(DVO_GOLDEN_DIR) || !defined(DVO_FUZZ_MODELS_DIR)
#error "DVO_GOLDEN_DIR and DVO_FUZZ_MODELS_DIR must name tests/golden and tests/fuzz/models"
#endif

namespace {

[[noreturn]] void oracle_failure(const char* what) {
  std::fprintf(stderr, "fuzz_push_frame: %s (last error: %s)\n", what, dvo_last_error());
  std::abort();
}

// The micro models of tests/fuzz/models (frames in well under a millisecond) and the richest
// golden one (DPT, adapters, RoPE on the odd 7x5 grid).
const char* const kModels[] = {DVO_FUZZ_MODELS_DIR "/linear-cosine.dvo", DVO_FUZZ_MODELS_DIR "/linear-ad-rope.dvo",
                               DVO_FUZZ_MODELS_DIR "/dpt-ad-rope.dvo", DVO_FUZZ_MODELS_DIR "/dpte-cosine.dvo",
                               DVO_GOLDEN_DIR "/dvo_dpt_ad-rope/model.dvo"};
constexpr int kNumModels = sizeof(kModels) / sizeof(kModels[0]);
// Bounds the work per input: the largest image is 2^18 pixels.
constexpr int kMaxSide = 4096;
constexpr long kMaxPixels = 1 << 18;

dvo_model* model(int index) {
  static dvo_model* models[kNumModels] = {};
  if (!models[index]) {
    if (dvo_model_open_file(kModels[index], &models[index]) != DVO_OK) {
      std::fprintf(stderr, "fuzz_push_frame: cannot open %s: %s\n", kModels[index], dvo_last_error());
      std::abort();
    }
  }
  return models[index];
}

void check_result(const dvo_frame_result& r, const dvo_model_info& info) {
  for (int y = 0; y < r.depth_height; ++y)
    for (int x = 0; x < r.depth_width; ++x) {
      const float d = r.depth[y * r.depth_stride + x];
      if (!(d >= info.min_depth && d <= info.max_depth)) oracle_failure("depth not finite or out of range");
    }
  for (float v : r.pose) if (!std::isfinite(v)) oracle_failure("pose not finite");
  for (float v : r.pose6) if (!std::isfinite(v)) oracle_failure("pose6 not finite");
}

struct Frame {
  std::vector<uint8_t> bytes;
  dvo_image image{};
};

Frame make_frame(int w, int h, int stride, const uint8_t* pixels, std::size_t n, std::size_t shift) {
  Frame f;
  // The input's pixel bytes from `shift` on, repeated (zeros when there are none).
  f.bytes.assign(std::size_t(stride) * (h - 1) + std::size_t(3) * w, 0);
  if (n) {
    shift %= n;
    std::size_t i = std::min(n - shift, f.bytes.size());
    std::memcpy(f.bytes.data(), pixels + shift, i);
    for (; i < f.bytes.size(); i += std::min(i, f.bytes.size() - i))
      std::memcpy(f.bytes.data() + i, f.bytes.data(), std::min(i, f.bytes.size() - i));
  }
  f.image = dvo_image{f.bytes.data(), w, h, stride};
  return f;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 8) return 0;
  const int index = data[0] % kNumModels;
  int w = data[1] | (data[2] << 8);
  int h = data[3] | (data[4] << 8);
  const bool bgr = data[5] & 1;
  const int pad = data[5] >> 1;
  const int frames = 1 + data[6] % 4;
  const int flags = data[7];
  const uint8_t* pixels = data + 8;
  const std::size_t n = size - 8;

  dvo_model* m = model(index);
  dvo_model_info info;
  dvo_model_get_info(m, &info);
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = 1;
  o.pixel_format = bgr ? DVO_PIXEL_BGR8 : DVO_PIXEL_RGB8;
  o.input_width = w;
  o.input_height = h;
  if (flags & 8) {  // the photometric pose refinement on the fuzzed frames (docs/API.md)
    o.pose_refine = 1;
    o.fx = o.fy = 0.8f * info.width;
    o.cx = 0.5f * info.width - 0.5f;
    o.cy = 0.5f * info.height - 0.5f;
  }
  dvo_session* s = nullptr;
  const dvo_status created = dvo_session_create(m, &o, &s);
  const bool valid_size = (w == 0 && h == 0) || (w > 0 && h > 0 && w <= 16384 && h <= 16384);
  if (created != DVO_OK) {
    if (valid_size || created != DVO_ERROR_INVALID_ARGUMENT) oracle_failure("session refused valid options");
    return 0;
  }
  if (!valid_size) oracle_failure("session accepted an invalid input size");
  if (w == 0) w = info.width, h = info.height;
  if (w > kMaxSide || h > kMaxSide || long(w) * h > kMaxPixels) {
    dvo_session_destroy(s);
    return 0;
  }
  const int stride = 3 * w + pad;

  // The reference when frames are refused: the same good frames, nothing else offered.
  dvo_session* ref = nullptr;
  if ((flags & 6) && dvo_session_create(m, &o, &ref) != DVO_OK) oracle_failure("second session refused");
  dvo_frame_result r, rr;
  for (int k = 0; k < frames; ++k) {
    const Frame f = make_frame(w, h, stride, pixels, n, std::size_t(k));
    if ((flags & 1) && k == frames - 1) {
      dvo_session_reset(s);
      if (ref) dvo_session_reset(ref);
    }
    if (flags & 2) {
      const int ow = w == 1 ? 2 : w - 1;
      const Frame other = make_frame(ow, h, 3 * ow, pixels, n, 0);
      if (dvo_session_push_frame(s, &other.image, &r) != DVO_ERROR_INVALID_ARGUMENT)
        oracle_failure("a frame of another size was not refused");
    }
    if (flags & 4) {
      dvo_image bad = f.image;
      bad.stride_bytes = 3 * w - 1;
      if (dvo_session_push_frame(s, &bad, &r) != DVO_ERROR_INVALID_ARGUMENT)
        oracle_failure("a short stride was not refused");
    }
    if (dvo_session_push_frame(s, &f.image, &r) != DVO_OK) oracle_failure("a good frame was refused");
    check_result(r, info);
    if (!ref) continue;
    if (dvo_session_push_frame(ref, &f.image, &rr) != DVO_OK) oracle_failure("a good frame was refused");
    if (std::memcmp(r.depth, rr.depth, sizeof(float) * std::size_t(r.depth_stride) * r.depth_height) != 0 ||
        std::memcmp(r.pose6, rr.pose6, sizeof(r.pose6)) != 0 || r.frame_index != rr.frame_index)
      oracle_failure("a refused frame changed the stream");
  }
  dvo_session_destroy(ref);
  dvo_session_destroy(s);
  return 0;
}
