// Soak: a long stream through one session (10,000 frames by default, DVO_SOAK_FRAMES to change):
// resident memory stays constant and a repeated frame pair gives bit-identical outputs every
// time, resets included. ctest label "soak" (docs/RELIABILITY.md has the figures).
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>

#include "reliability_util.h"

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
  int mismatches = 0, resets = 0;
  dvo_frame_result r;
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
    FrameOutput out = capture_output(r);
    if (!have_ref[key]) {
      ref[key] = std::move(out);
      have_ref[key] = true;
    } else {
      out.index = ref[key].index;  // the stream position differs, the outputs must not
      if (!same_bits(out, ref[key]) && ++mismatches <= 5) ADD_FAILURE() << "frame " << i << " drifted";
    }
    prev = cur;
    if (i == 99) rss_warm = resident_kib();
    if (i >= 99 && i % 100 == 99) rss_max = std::max(rss_max, resident_kib());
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
}

// DVO_SOAK_CASE / DVO_SOAK_THREADS pick another golden case or thread count.
TEST(Soak, TenThousandFramesConstantMemoryNoDrift) {
  const char* name = std::getenv("DVO_SOAK_CASE");
  const char* threads = std::getenv("DVO_SOAK_THREADS");
  soak(name ? name : "dvo_dpt_ad-rope", threads ? std::max(1, std::atoi(threads)) : 2);
}

}  // namespace
}  // namespace dvo_test
