// Sessions: token reuse, the arena contract, no allocation per frame, threads, input checks.
#include <gtest/gtest.h>

#include <dirent.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <thread>

#include "alloc_counter.h"
#include "test_util.h"

namespace dvo_test {
namespace {

struct Output {
  std::vector<float> depth;
  float pose6[6];
  float pose[16];
  int first;
};

Output capture(const dvo_frame_result& r) {
  Output o;
  o.depth.assign(r.depth, r.depth + std::size_t(r.depth_width) * r.depth_height);
  std::memcpy(o.pose6, r.pose6, sizeof(o.pose6));
  std::memcpy(o.pose, r.pose, sizeof(o.pose));
  o.first = r.is_first_frame;
  return o;
}

// A stream longer than the golden frames, revisiting them: f0 f1 f2 f1 f0.
std::vector<const std::vector<uint8_t>*> long_stream() {
  const auto& f = golden().frames;
  return {&f[0], &f[1], &f[2], &f[1], &f[0]};
}

struct Fixture {
  ModelHandle model;
  explicit Fixture(const GoldenCase& c) {
    EXPECT_EQ(dvo_model_open_file(c.model_path.c_str(), &model.m), DVO_OK) << dvo_last_error();
  }
};

class EveryCase : public ::testing::TestWithParam<std::size_t> {};

TEST_P(EveryCase, TokenReuseEqualsRecomputingEachPair) {
  const GoldenCase& c = golden().cases[GetParam()];
  Fixture fx(c);
  const int w = golden().width, h = golden().height;
  const auto frames = long_stream();

  SessionHandle stream;
  ASSERT_EQ(dvo_session_create(fx.model.m, nullptr, &stream.s), DVO_OK) << dvo_last_error();
  std::vector<Output> streamed;
  for (const auto* f : frames) {
    const dvo_image img = image_of(*f, w, h);
    dvo_frame_result r;
    ASSERT_EQ(dvo_session_push_frame(stream.s, &img, &r), DVO_OK) << dvo_last_error();
    streamed.push_back(capture(r));
  }
  dvo_session_stats st;
  ASSERT_EQ(dvo_session_get_stats(stream.s, &st), DVO_OK);
  EXPECT_EQ(st.frames, frames.size());
  EXPECT_EQ(st.encoder_runs, frames.size()) << "the encoder must run once per frame, not twice per pair";

  SessionHandle pairs;
  ASSERT_EQ(dvo_session_create(fx.model.m, nullptr, &pairs.s), DVO_OK);
  for (std::size_t i = 1; i < frames.size(); ++i) {
    ASSERT_EQ(dvo_session_reset(pairs.s), DVO_OK);
    const dvo_image prev = image_of(*frames[i - 1], w, h), cur = image_of(*frames[i], w, h);
    dvo_frame_result r;
    ASSERT_EQ(dvo_session_push_frame(pairs.s, &prev, &r), DVO_OK);
    ASSERT_EQ(dvo_session_push_frame(pairs.s, &cur, &r), DVO_OK);
    const Output o = capture(r);
    EXPECT_LE(rel_l2(streamed[i].depth.data(), o.depth.data(), o.depth.size()), 1e-6) << "frame " << i;
    EXPECT_LE(rel_l2(streamed[i].pose6, o.pose6, 6), 1e-6) << "frame " << i;
    EXPECT_EQ(streamed[i].first, 0);
  }
  // The pair session encoded every frame of every pair.
  ASSERT_EQ(dvo_session_get_stats(pairs.s, &st), DVO_OK);
  EXPECT_EQ(st.encoder_runs, 2 * (frames.size() - 1));
}

TEST_P(EveryCase, NoHeapAllocationPerFrame) {
  const GoldenCase& c = golden().cases[GetParam()];
  Fixture fx(c);
  for (int threads : {1, 2}) {
    dvo_session_options o = dvo_session_default_options();
    o.num_threads = threads;
    SessionHandle s;
    ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
    std::vector<dvo_image> images;
    for (const auto* f : long_stream()) images.push_back(image_of(*f, golden().width, golden().height));
    dvo_frame_result r;
    start_counting_allocations();
    for (const dvo_image& img : images) ASSERT_EQ(dvo_session_push_frame(s.s, &img, &r), DVO_OK);
    ASSERT_EQ(dvo_session_reset(s.s), DVO_OK);
    ASSERT_EQ(dvo_session_push_frame(s.s, &images[0], &r), DVO_OK);
    EXPECT_EQ(stop_counting_allocations(), 0u) << threads << " threads";
  }
}

TEST_P(EveryCase, ArenaReportedIsArenaUsed) {
  const GoldenCase& c = golden().cases[GetParam()];
  Fixture fx(c);
  const dvo_session_options o = dvo_session_default_options();
  dvo_arena_info info;
  ASSERT_EQ(dvo_session_arena_size(fx.model.m, &o, &info), DVO_OK);
  EXPECT_GE(info.arena_bytes, info.lower_bound_bytes);
  EXPECT_GE(info.lower_bound_bytes, info.persistent_bytes);
  EXPECT_GT(info.persistent_bytes, 0u);
  EXPECT_GT(info.num_buffers, 4);

  // A caller arena of exactly that size, fenced by guard bytes the session must never touch.
  constexpr std::size_t kGuard = 4096;
  AlignedBytes mem = aligned_copy(nullptr, 0);
  mem = aligned_copy(std::vector<uint8_t>(info.arena_bytes + 2 * kGuard, 0xA5).data(), info.arena_bytes + 2 * kGuard);
  dvo_session_options with_arena = o;
  with_arena.arena = mem.get() + kGuard;
  with_arena.arena_size = info.arena_bytes;
  SessionHandle s;
  ASSERT_EQ(dvo_session_create(fx.model.m, &with_arena, &s.s), DVO_OK) << dvo_last_error();
  SessionHandle own;
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &own.s), DVO_OK);
  for (const auto* f : long_stream()) {
    const dvo_image img = image_of(*f, golden().width, golden().height);
    dvo_frame_result a, b;
    ASSERT_EQ(dvo_session_push_frame(s.s, &img, &a), DVO_OK);
    EXPECT_GE(reinterpret_cast<const uint8_t*>(a.depth), mem.get() + kGuard);
    EXPECT_LT(reinterpret_cast<const uint8_t*>(a.depth), mem.get() + kGuard + info.arena_bytes);
    const Output oa = capture(a);
    ASSERT_EQ(dvo_session_push_frame(own.s, &img, &b), DVO_OK);
    const Output ob = capture(b);
    EXPECT_EQ(oa.depth, ob.depth);
  }
  for (std::size_t i = 0; i < kGuard; ++i) {
    ASSERT_EQ(mem.get()[i], 0xA5) << "write before the arena at " << i;
    ASSERT_EQ(mem.get()[kGuard + info.arena_bytes + i], 0xA5) << "write past the arena at " << i;
  }
  dvo_session_stats st;
  ASSERT_EQ(dvo_session_get_stats(s.s, &st), DVO_OK);
  EXPECT_EQ(st.arena_bytes, info.arena_bytes);
  EXPECT_EQ(st.lower_bound_bytes, info.lower_bound_bytes);

  // One byte short is refused with a clear status.
  with_arena.arena_size = info.arena_bytes - 1;
  SessionHandle small;
  EXPECT_EQ(dvo_session_create(fx.model.m, &with_arena, &small.s), DVO_ERROR_BUFFER_TOO_SMALL);
  EXPECT_EQ(small.s, nullptr);
  EXPECT_NE(std::strstr(dvo_last_error(), "arena"), nullptr) << dvo_last_error();
  // A misaligned arena too.
  with_arena.arena = mem.get() + kGuard + 8;
  with_arena.arena_size = info.arena_bytes;
  EXPECT_EQ(dvo_session_create(fx.model.m, &with_arena, &small.s), DVO_ERROR_INVALID_ARGUMENT);
}

TEST_P(EveryCase, OneAndTwoThreadsGiveIdenticalResults) {
  const GoldenCase& c = golden().cases[GetParam()];
  Fixture fx(c);
  std::vector<Output> results[2];
  for (int t = 0; t < 2; ++t) {
    dvo_session_options o = dvo_session_default_options();
    o.num_threads = t + 1;
    SessionHandle s;
    ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
    for (const auto* f : long_stream()) {
      const dvo_image img = image_of(*f, golden().width, golden().height);
      dvo_frame_result r;
      ASSERT_EQ(dvo_session_push_frame(s.s, &img, &r), DVO_OK);
      results[t].push_back(capture(r));
    }
  }
  for (std::size_t i = 0; i < results[0].size(); ++i) {
    EXPECT_EQ(results[0][i].depth, results[1][i].depth) << "frame " << i;
    EXPECT_EQ(0, std::memcmp(results[0][i].pose6, results[1][i].pose6, sizeof(float) * 6)) << "frame " << i;
  }
}

std::string case_name(const ::testing::TestParamInfo<std::size_t>& info) {
  std::string n = golden().cases[info.param].name;
  for (char& ch : n)
    if (!std::isalnum(static_cast<unsigned char>(ch))) ch = '_';
  return n;
}
INSTANTIATE_TEST_SUITE_P(Golden, EveryCase, ::testing::Range<std::size_t>(0, golden().cases.size()), case_name);

int count_threads() {
  int n = 0;
  DIR* d = opendir("/proc/self/task");
  if (!d) return -1;
  while (dirent* e = readdir(d))
    if (e->d_name[0] != '.') ++n;
  closedir(d);
  return n;
}

// The thread count once it stops changing: a joined thread's /proc entry may outlive the join for
// a moment (qemu-user reaps its threads asynchronously), so read until two reads 20 ms apart agree.
int settled_thread_count() {
  int last = count_threads();
  for (int i = 0; i < 100; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    const int now = count_threads();
    if (now == last) return now;
    last = now;
  }
  return last;
}

TEST(Session, OneThreadCreatesNoThreadTwoCreateOne) {
  Fixture fx(golden().cases[0]);
  // ThreadSanitizer starts a helper thread of its own at the process's first pthread_create:
  // start and join one thread first, so `before` counts it and only the session's threads differ.
  std::thread([] {}).join();
  const int before = settled_thread_count();
  ASSERT_GT(before, 0);
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = 1;
  {
    SessionHandle s;
    ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
    EXPECT_EQ(settled_thread_count(), before);
  }
  o.num_threads = 2;
  SessionHandle s;
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
  EXPECT_EQ(settled_thread_count(), before + 1);
}

TEST(Session, AllocationCounterSeesAllocations) {
  // The zero-allocation tests are only meaningful if the counter counts.
  // The pointer escapes through a volatile: clang may elide a new/delete pair it can see whole
  // (it does at -O2 in the TSan build), and then there would be nothing to count.
  static std::vector<int>* volatile escaped;
  start_counting_allocations();
  escaped = new std::vector<int>(100);
  const uint64_t n = stop_counting_allocations();
  delete escaped;
  EXPECT_GE(n, 1u);
}

TEST(Session, ResetStartsANewStream) {
  Fixture fx(golden().cases[0]);
  SessionHandle s;
  ASSERT_EQ(dvo_session_create(fx.model.m, nullptr, &s.s), DVO_OK);
  const int w = golden().width, h = golden().height;
  const dvo_image a = image_of(golden().frames[0], w, h), b = image_of(golden().frames[1], w, h);
  dvo_frame_result r0, r1, r2;
  ASSERT_EQ(dvo_session_push_frame(s.s, &a, &r0), DVO_OK);
  const Output first = capture(r0);
  ASSERT_EQ(dvo_session_push_frame(s.s, &b, &r1), DVO_OK);
  EXPECT_EQ(r1.is_first_frame, 0);
  EXPECT_EQ(r1.frame_index, 1u);
  ASSERT_EQ(dvo_session_reset(s.s), DVO_OK);
  ASSERT_EQ(dvo_session_push_frame(s.s, &a, &r2), DVO_OK);
  EXPECT_EQ(r2.is_first_frame, 1);
  EXPECT_EQ(r2.frame_index, 0u);
  EXPECT_EQ(capture(r2).depth, first.depth) << "after reset the first frame is decoded against itself again";
}

TEST(Session, BgrAndPaddedStrideMatchPackedRgb) {
  Fixture fx(golden().cases[0]);
  const int w = golden().width, h = golden().height;
  const std::vector<uint8_t>& rgb = golden().frames[1];
  const int stride = 3 * w + 13;
  std::vector<uint8_t> bgr_padded(std::size_t(stride) * h, 0x77);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c) bgr_padded[std::size_t(y) * stride + 3 * x + c] = rgb[(std::size_t(y) * w + x) * 3 + 2 - c];

  SessionHandle s_rgb, s_bgr;
  ASSERT_EQ(dvo_session_create(fx.model.m, nullptr, &s_rgb.s), DVO_OK);
  dvo_session_options o = dvo_session_default_options();
  o.pixel_format = DVO_PIXEL_BGR8;
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s_bgr.s), DVO_OK);
  const dvo_image a = image_of(rgb, w, h);
  const dvo_image b{bgr_padded.data(), w, h, stride};
  dvo_frame_result ra, rb;
  ASSERT_EQ(dvo_session_push_frame(s_rgb.s, &a, &ra), DVO_OK);
  const Output oa = capture(ra);
  ASSERT_EQ(dvo_session_push_frame(s_bgr.s, &b, &rb), DVO_OK);
  EXPECT_EQ(capture(rb).depth, oa.depth);
}

TEST(Session, ResizesFramesOfTheConfiguredInputSize) {
  Fixture fx(golden().cases[0]);
  const int w = golden().width, h = golden().height;
  // A 2x nearest-neighbour upscale: bilinear (align_corners=false) back down to the model size
  // samples between the duplicated pixels and returns the original values.
  std::vector<uint8_t> big(std::size_t(4) * w * h * 3);
  const std::vector<uint8_t>& src = golden().frames[1];
  for (int y = 0; y < 2 * h; ++y)
    for (int x = 0; x < 2 * w; ++x)
      for (int c = 0; c < 3; ++c) big[(std::size_t(y) * 2 * w + x) * 3 + c] = src[(std::size_t(y / 2) * w + x / 2) * 3 + c];
  dvo_session_options o = dvo_session_default_options();
  o.input_width = 2 * w;
  o.input_height = 2 * h;
  SessionHandle resized, plain;
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &resized.s), DVO_OK);
  ASSERT_EQ(dvo_session_create(fx.model.m, nullptr, &plain.s), DVO_OK);
  const dvo_image a = image_of(big, 2 * w, 2 * h), b = image_of(src, w, h);
  dvo_frame_result ra, rb;
  ASSERT_EQ(dvo_session_push_frame(resized.s, &a, &ra), DVO_OK) << dvo_last_error();
  const Output oa = capture(ra);
  ASSERT_EQ(dvo_session_push_frame(plain.s, &b, &rb), DVO_OK);
  EXPECT_LE(rel_l2(oa.depth.data(), rb.depth, oa.depth.size()), 1e-6);
  // The model-size frame is now the wrong size for the resizing session.
  EXPECT_EQ(dvo_session_push_frame(resized.s, &b, &ra), DVO_ERROR_INVALID_ARGUMENT);
}

TEST(BadInput, NullPointersAndBadOptions) {
  Fixture fx(golden().cases[0]);
  const int w = golden().width, h = golden().height;
  dvo_session* s = nullptr;
  dvo_model* m = nullptr;
  EXPECT_EQ(dvo_model_open_file(nullptr, &m), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_model_open_file(golden().cases[0].model_path.c_str(), nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_model_open_memory(nullptr, 100, &m), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_model_get_info(nullptr, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_create(nullptr, nullptr, &s), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_create(fx.model.m, nullptr, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_arena_size(nullptr, nullptr, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_reset(nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_get_stats(nullptr, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  dvo_model_close(nullptr);
  dvo_session_destroy(nullptr);

  struct BadOption {
    const char* what;
    void (*apply)(dvo_session_options*);
  } bad[] = {
      {"zero threads", [](dvo_session_options* o) { o->num_threads = 0; }},
      {"negative threads", [](dvo_session_options* o) { o->num_threads = -3; }},
      {"too many threads", [](dvo_session_options* o) { o->num_threads = 1000; }},
      {"width only", [](dvo_session_options* o) { o->input_width = 64; }},
      {"negative size", [](dvo_session_options* o) { o->input_width = o->input_height = -5; }},
      {"pixel format", [](dvo_session_options* o) { o->pixel_format = static_cast<dvo_pixel_format>(7); }},
  };
  for (const BadOption& b : bad) {
    dvo_session_options o = dvo_session_default_options();
    b.apply(&o);
    EXPECT_EQ(dvo_session_create(fx.model.m, &o, &s), DVO_ERROR_INVALID_ARGUMENT) << b.what;
    EXPECT_EQ(s, nullptr) << b.what;
    EXPECT_GT(std::strlen(dvo_last_error()), 10u) << b.what;
    dvo_arena_info info;
    EXPECT_EQ(dvo_session_arena_size(fx.model.m, &o, &info), DVO_ERROR_INVALID_ARGUMENT) << b.what;
  }

  SessionHandle session;
  ASSERT_EQ(dvo_session_create(fx.model.m, nullptr, &session.s), DVO_OK);
  const std::vector<uint8_t>& f = golden().frames[0];
  dvo_frame_result r;
  dvo_image img = image_of(f, w, h);
  EXPECT_EQ(dvo_session_push_frame(session.s, nullptr, &r), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_push_frame(session.s, &img, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_push_frame(nullptr, &img, &r), DVO_ERROR_INVALID_ARGUMENT);
  struct BadImage {
    const char* what;
    dvo_image image;
    const char* message_part;
  } images[] = {
      {"null data", {nullptr, w, h, 3 * w}, "null"},
      {"wrong width", {f.data(), w - 16, h, 3 * w}, "frame is"},
      {"wrong height", {f.data(), w, h + 1, 3 * w}, "frame is"},
      {"zero size", {f.data(), 0, 0, 0}, "frame is"},
      {"short stride", {f.data(), w, h, 3 * w - 1}, "stride"},
      {"zero stride", {f.data(), w, h, 0}, "stride"},
      {"negative stride", {f.data(), w, h, -3 * w}, "stride"},
  };
  for (const BadImage& b : images) {
    EXPECT_EQ(dvo_session_push_frame(session.s, &b.image, &r), DVO_ERROR_INVALID_ARGUMENT) << b.what;
    EXPECT_NE(std::strstr(dvo_last_error(), b.message_part), nullptr) << b.what << ": " << dvo_last_error();
  }
  // A refused frame leaves the stream as it was: the next good frame is still the first.
  ASSERT_EQ(dvo_session_push_frame(session.s, &img, &r), DVO_OK);
  EXPECT_EQ(r.is_first_frame, 1);
}

TEST(Api, DefaultsAndInfo) {
  const dvo_session_options o = dvo_session_default_options();
  EXPECT_EQ(o.num_threads, 2);
  EXPECT_EQ(o.pixel_format, DVO_PIXEL_RGB8);
  EXPECT_EQ(o.arena, nullptr);
  Fixture fx(golden().cases[0]);
  dvo_model_info info;
  ASSERT_EQ(dvo_model_get_info(fx.model.m, &info), DVO_OK);
  EXPECT_EQ(info.width, golden().width);
  EXPECT_EQ(info.height, golden().height);
  EXPECT_EQ(info.format_version_major, DVO_FORMAT_VERSION_MAJOR);
  EXPECT_STREQ(info.variant, golden().cases[0].variant.c_str());
  EXPECT_GT(info.weight_bytes, 0u);
  EXPECT_STREQ(dvo_status_name(DVO_ERROR_INVALID_MODEL), "DVO_ERROR_INVALID_MODEL");
}

}  // namespace
}  // namespace dvo_test
