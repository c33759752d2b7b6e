// Soak: a long stream through one session (10,000 frames by default, DVO_SOAK_FRAMES to change):
// resident memory stays constant and a repeated frame pair gives bit-identical outputs every
// time, resets included. ctest label "soak" (docs/RELIABILITY.md has the figures).
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "reliability_util.h"

// Sanitizer builds also check the allocator's own count of live heap bytes, which is exact where
// VmRSS has 256 KiB of slack: a leak of a few bytes per frame shows there.
#if defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(thread_sanitizer)
#define DVO_SOAK_UNDER_SANITIZER 1
#endif
#endif
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define DVO_SOAK_UNDER_SANITIZER 1
#endif
#ifdef DVO_SOAK_UNDER_SANITIZER
#include <sanitizer/allocator_interface.h>
#endif

namespace dvo_test {
namespace {

int soak_frames() {
  const char* env = std::getenv("DVO_SOAK_FRAMES");
  const int n = env ? std::atoi(env) : 10000;
  return n > 10 ? n : 10;
}

void soak(const char* case_name, int threads) {
  const GoldenCase& c = golden_case(case_name);
  const int w = golden().width, h = golden().height;
  const int frames = soak_frames();
  ModelHandle model;
  ASSERT_EQ(dvo_model_open_file(c.model_path.c_str(), &model.m), DVO_OK) << dvo_last_error();
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = threads;
  SessionHandle s;
  ASSERT_EQ(dvo_session_create(model.m, &o, &s.s), DVO_OK) << dvo_last_error();

  // The expected output depends only on (previous frame, this frame): (none, A), (A, B), (B, A).
  const dvo_image a = image_of(golden().frames[0], w, h), b = image_of(golden().frames[1], w, h);
  FrameOutput ref[3];
  bool have_ref[3] = {false, false, false};
  int prev = -1;  // -1: no previous frame, 0: A, 1: B
  long rss_warm = 0, rss_max = 0;
#ifdef DVO_SOAK_UNDER_SANITIZER
  long long heap_warm = 0, heap_max = 0;  // live heap bytes
#endif
  int mismatches = 0, resets = 0;
  dvo_frame_result r;
  // The loop allocates nothing once the three references exist: each frame is captured into
  // `out`'s buffer. (A fresh copy per frame, freed again, would sit in ASan's quarantine, 256 MB
  // by default, and grow the resident set by the depth map's size every frame.)
  FrameOutput out;
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < frames; ++i) {
    if (i > 0 && i % 1000 == 500) {  // a reset now and then, mid-way through the pair
      ASSERT_EQ(dvo_session_reset(s.s), DVO_OK);
      prev = -1;
      ++resets;
    }
    const int cur = prev == 0 ? 1 : 0;
    ASSERT_EQ(dvo_session_push_frame(s.s, cur == 0 ? &a : &b, &r), DVO_OK) << "frame " << i << ": " << dvo_last_error();
    const int key = prev < 0 ? 0 : (cur == 1 ? 1 : 2);
    capture_into(r, &out);
    if (!have_ref[key]) {
      ref[key] = out;
      have_ref[key] = true;
    } else {
      out.index = ref[key].index;  // the stream position differs, the outputs must not
      if (!same_bits(out, ref[key]) && ++mismatches <= 5) ADD_FAILURE() << "frame " << i << " drifted";
    }
    prev = cur;
    if (i == 99) rss_warm = resident_kib();
    if (i >= 99 && i % 100 == 99) rss_max = std::max(rss_max, resident_kib());
#ifdef DVO_SOAK_UNDER_SANITIZER
    const long long heap = static_cast<long long>(__sanitizer_get_current_allocated_bytes());
    if (i == 99) heap_warm = heap;
    if (i >= 99 && i % 100 == 99) heap_max = std::max(heap_max, heap);
#endif
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const long rss_end = resident_kib();
  dvo_session_stats st;
  ASSERT_EQ(dvo_session_get_stats(s.s, &st), DVO_OK);
  EXPECT_EQ(st.frames, uint64_t(frames));
  EXPECT_EQ(st.encoder_runs, uint64_t(frames));
  EXPECT_EQ(mismatches, 0);
  std::printf("soak %s, %d threads: %d frames (%d resets) in %.1f s (%.2f ms/frame); VmRSS after 100 frames %ld KiB, "
              "at the end %ld KiB (%+ld KiB), highest sample %ld KiB; arena %zu bytes; %d drifted outputs\n",
              case_name, threads, frames, resets, seconds, 1e3 * seconds / frames, rss_warm, rss_end,
              rss_end - rss_warm, rss_max, st.arena_bytes, mismatches);
  ::testing::Test::RecordProperty("frames", frames);
  ::testing::Test::RecordProperty("rss_warm_kib", static_cast<int>(rss_warm));
  ::testing::Test::RecordProperty("rss_end_kib", static_cast<int>(rss_end));
  // Nothing is allocated per frame: the resident set must not grow (a few pages of slack for
  // the C library's and the test framework's own bookkeeping).
  EXPECT_LE(rss_max - rss_warm, 256) << "resident memory grew during the stream";
  EXPECT_LE(rss_end - rss_warm, 256);
#ifdef DVO_SOAK_UNDER_SANITIZER
  // Not one byte more is live at any sample than at frame 100.
  std::printf("soak: live heap after 100 frames %lld bytes, highest sample %lld bytes (%+lld)\n", heap_warm,
              heap_max, heap_max - heap_warm);
  ::testing::Test::RecordProperty("heap_warm_bytes", std::to_string(heap_warm));
  ::testing::Test::RecordProperty("heap_max_bytes", std::to_string(heap_max));
  EXPECT_GT(heap_warm, 0) << "the allocator reports no live heap: the measure is broken";
  EXPECT_EQ(heap_max, heap_warm) << "live heap grew during the stream";
#endif
}

// DVO_SOAK_CASE / DVO_SOAK_THREADS pick another golden case or thread count.
TEST(Soak, LongStreamConstantMemoryNoDrift) {
  const char* name = std::getenv("DVO_SOAK_CASE");
  const char* threads = std::getenv("DVO_SOAK_THREADS");
  soak(name ? name : "dvo_dpt_ad-rope", threads ? std::max(1, std::atoi(threads)) : 2);
}

}  // namespace
}  // namespace dvo_test
