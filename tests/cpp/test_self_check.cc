// The run-time self-check (docs/EVALUATION.md).
//
// Kernel level, with ground truth: a ray-cast textured room (exact depth and poses) stands in for
// the model, so the score can be judged: high on clean consecutive pairs, lower on the same pairs
// with the current frame blurred, occluded (a near object the previous frame does not have), or
// with a frame dropped (frames t-2 and t checked with the one-frame motion T_{t-1,t}, what a
// tracker that expects consecutive frames would use). Plus analytic cases and an independent
// double-precision re-implementation of the warp.
//
// Session level: the self-check's buffers are part of the plan (exact arena with guard bytes, no
// allocation per frame, 1 and 2 threads bit-identical), off changes nothing, missing intrinsics
// are refused with a clear message, the first frame of a stream reports quality -1.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <vector>

#include "alloc_counter.h"
#include "dvo/kernels/reference.h"
#include "room_scene.h"
#include "test_util.h"

namespace dvo_test {
namespace {

namespace k = dvo::kernels::ref;

using namespace room;

struct Check {
  k::SelfCheckScore score;
  std::vector<float> confidence;
};

Check run_check(const std::vector<float>& grey, const std::vector<float>& depth, const std::vector<float>& prev_grey,
                const std::vector<float>& prev_depth, const std::array<float, 12>& pose, int w = kW, int h = kH,
                float fx = kFx, float fy = kFy, float cx = kCx, float cy = kCy) {
  Check c;
  c.confidence.assign(std::size_t(w) * h, -1.0f);
  std::vector<double> stats(std::size_t(h) * k::kSelfCheckRowStats, -1.0);
  k::SelfCheckArgs a;
  a.depth = depth.data();
  a.prev_depth = prev_depth.data();
  a.grey = grey.data();
  a.prev_grey = prev_grey.data();
  a.width = w;
  a.height = h;
  a.fx = fx;
  a.fy = fy;
  a.cx = cx;
  a.cy = cy;
  std::copy(pose.begin(), pose.end(), a.pose);
  a.confidence = c.confidence.data();
  a.row_stats = stats.data();
  k::self_check_rows(a, 0, h);
  c.score = k::self_check_reduce(stats.data(), w, h);
  return c;
}

std::vector<float> box_blur(const std::vector<float>& img, int radius) {
  std::vector<float> out(img.size());
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      double s = 0;
      int n = 0;
      for (int dy = -radius; dy <= radius; ++dy)
        for (int dx = -radius; dx <= radius; ++dx) {
          const int yy = std::clamp(y + dy, 0, kH - 1), xx = std::clamp(x + dx, 0, kW - 1);
          s += img[std::size_t(yy) * kW + xx];
          ++n;
        }
      out[std::size_t(y) * kW + x] = static_cast<float>(s / n);
    }
  return out;
}

// ---- kernel tests ---------------------------------------------------------------------------

TEST(SelfCheckKernel, GreyIsLumaAndResizesLikeThePatchExtraction) {
  const View& v = sequence()[0];
  for (std::size_t i = 0; i < v.grey.size(); i += 97) {
    const float r = v.rgb[3 * i] / 255.0f, g = v.rgb[3 * i + 1] / 255.0f, b = v.rgb[3 * i + 2] / 255.0f;
    EXPECT_NEAR(v.grey[i], 0.299f * r + 0.587f * g + 0.114f * b, 1e-6f);
  }
  // BGR input and a padded stride give the same grey.
  const int stride = 3 * kW + 7;
  std::vector<uint8_t> bgr(std::size_t(stride) * kH, 0);
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x)
      for (int c = 0; c < 3; ++c) bgr[std::size_t(y) * stride + 3 * x + c] = v.rgb[(std::size_t(y) * kW + x) * 3 + 2 - c];
  std::vector<float> g2(v.grey.size());
  k::image_to_grey(bgr.data(), kW, kH, stride, true, g2.data(), kW, kH, 0, kH);
  EXPECT_EQ(g2, v.grey);
  // A 2x nearest-neighbour upscale resized back (align_corners=false) gives the original.
  std::vector<uint8_t> big(std::size_t(4) * kW * kH * 3);
  for (int y = 0; y < 2 * kH; ++y)
    for (int x = 0; x < 2 * kW; ++x)
      for (int c = 0; c < 3; ++c)
        big[(std::size_t(y) * 2 * kW + x) * 3 + c] = v.rgb[(std::size_t(y / 2) * kW + x / 2) * 3 + c];
  k::image_to_grey(big.data(), 2 * kW, 2 * kH, 6 * kW, false, g2.data(), kW, kH, 0, kH);
  for (std::size_t i = 0; i < g2.size(); ++i) ASSERT_NEAR(g2[i], v.grey[i], 1e-5f) << i;
}

TEST(SelfCheckKernel, BilinearSampler) {
  const std::vector<float> m = {0, 1, 2, 10, 11, 12};  // 3 x 2
  float v = -1;
  ASSERT_TRUE(k::sample_bilinear(m.data(), 3, 2, 0.5f, 0.5f, &v));
  EXPECT_FLOAT_EQ(v, 5.5f);
  ASSERT_TRUE(k::sample_bilinear(m.data(), 3, 2, 2.0f, 1.0f, &v));  // the last pixel centre is inside
  EXPECT_FLOAT_EQ(v, 12.0f);
  ASSERT_TRUE(k::sample_bilinear(m.data(), 3, 2, 1.25f, 0.0f, &v));
  EXPECT_FLOAT_EQ(v, 1.25f);
  v = -1;
  EXPECT_FALSE(k::sample_bilinear(m.data(), 3, 2, 2.001f, 0.5f, &v));
  EXPECT_FALSE(k::sample_bilinear(m.data(), 3, 2, -0.001f, 0.5f, &v));
  EXPECT_FALSE(k::sample_bilinear(m.data(), 3, 2, 0.5f, std::nanf(""), &v));
  EXPECT_EQ(v, -1);
}

TEST(SelfCheckKernel, PoseMatrixIsRodrigues) {
  const float p6[6] = {0.1f, -0.2f, 0.3f, 1.0f, 2.0f, 3.0f};
  float m[12];
  k::pose6_to_matrix(p6, m);
  // Orthonormal, det +1, the axis is fixed, the translation is copied.
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double d = 0;
      for (int l = 0; l < 3; ++l) d += double(m[4 * i + l]) * m[4 * j + l];
      EXPECT_NEAR(d, i == j ? 1.0 : 0.0, 1e-6);
    }
  for (int i = 0; i < 3; ++i) {
    const double r = m[4 * i] * 0.1 + m[4 * i + 1] * -0.2 + m[4 * i + 2] * 0.3;
    EXPECT_NEAR(r, p6[i], 1e-6);
    EXPECT_EQ(m[4 * i + 3], p6[3 + i]);
  }
  const double angle = std::acos((m[0] + m[5] + m[10] - 1.0) / 2.0);
  EXPECT_NEAR(angle, std::sqrt(0.01 + 0.04 + 0.09), 1e-6);
}

TEST(SelfCheckKernel, IdentityOnTheSameFrameIsPerfect) {
  const View& v = sequence()[3];
  const std::array<float, 12> eye = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
  const Check c = run_check(v.grey, v.depth, v.grey, v.depth, eye);
  EXPECT_GT(c.score.valid_fraction, 0.99f);
  EXPECT_GT(c.score.quality, 0.99f);
  EXPECT_LT(c.score.photometric, 1e-4f);
  EXPECT_LT(c.score.ddiff, 1e-5f);
  EXPECT_GT(c.score.consistent_fraction, 0.999f);
}

TEST(SelfCheckKernel, FrontoParallelWallAnalytic) {
  // A wall at z = 2 in the current camera; the previous camera is 0.1 further back
  // (X_prev = X_cur + (0, 0, 0.1)): it saw the wall at 2.1.
  const int w = 40, h = 30;
  const std::vector<float> depth(w * h, 2.0f), grey(w * h, 0.5f);
  std::array<float, 12> T = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0.1f};
  const Check good = run_check(grey, depth, grey, std::vector<float>(w * h, 2.1f), T, w, h, 30, 30, 19.5f, 14.5f);
  EXPECT_EQ(good.score.valid_fraction, 1.0f);  // the wall shrinks towards the centre: all inside
  EXPECT_NEAR(good.score.ddiff, 0.0f, 1e-6f);
  EXPECT_NEAR(good.score.quality, 1.0f, 1e-6f);
  // A previous depth that missed the motion: D_diff = 0.1 / 4.1 everywhere.
  const Check off = run_check(grey, depth, grey, std::vector<float>(w * h, 2.0f), T, w, h, 30, 30, 19.5f, 14.5f);
  EXPECT_NEAR(off.score.ddiff, 0.1f / 4.1f, 1e-6f);
  for (float c : off.confidence) ASSERT_NEAR(c, 1.0f - 0.1f / 4.1f, 1e-6f);
  // Far off: D_diff = 1 / 3 > 0.15, nothing consistent, quality 0, still valid.
  const Check far = run_check(grey, depth, grey, std::vector<float>(w * h, 4.2f), T, w, h, 30, 30, 19.5f, 14.5f);
  EXPECT_EQ(far.score.quality, 0.0f);
  EXPECT_EQ(far.score.valid_fraction, 1.0f);
  EXPECT_EQ(far.score.consistent_fraction, 0.0f);
  // Photometric agreement: a grey difference of 0.05 with tau 0.1 halves the score.
  const Check photo =
      run_check(grey, depth, std::vector<float>(w * h, 0.55f), std::vector<float>(w * h, 2.1f), T, w, h, 30, 30, 19.5f,
                14.5f);
  EXPECT_NEAR(photo.score.photometric, 0.05f, 1e-6f);
  EXPECT_NEAR(photo.score.quality, 0.5f, 1e-5f);
  // A sideways move of a whole image width: nothing projects inside, no pixel is valid.
  T = {1, 0, 0, 3.0f, 0, 1, 0, 0, 0, 0, 1, 0};
  const Check gone = run_check(grey, depth, grey, depth, T, w, h, 30, 30, 19.5f, 14.5f);
  EXPECT_EQ(gone.score.valid_fraction, 0.0f);
  EXPECT_EQ(gone.score.quality, 0.0f);
  for (float c : gone.confidence) ASSERT_EQ(c, 0.0f);
  // Points behind the previous camera are invalid too.
  T = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, -5.0f};
  EXPECT_EQ(run_check(grey, depth, grey, depth, T, w, h, 30, 30, 19.5f, 14.5f).score.valid_fraction, 0.0f);
}

// Independent double-precision implementation of the definition (docs/EVALUATION.md).
TEST(SelfCheckKernel, MatchesAnIndependentImplementation) {
  const View& cur = sequence()[5];
  const View& prev = sequence()[4];
  const std::array<float, 12> T = relative(camera_at(4), camera_at(5));
  // Perturb the depth so that every branch (consistent, inconsistent) is taken.
  std::vector<float> depth = cur.depth;
  for (std::size_t i = 0; i < depth.size(); ++i)
    if ((i / 7) % 5 == 0) depth[i] *= 1.5f;
  const Check c = run_check(cur.grey, depth, prev.grey, prev.depth, T);
  double valid = 0, score = 0, photo = 0, dsum = 0;
  int compared = 0;
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      const double d = depth[y * kW + x];
      const double X[3] = {(x - kCx) / kFx * d, (y - kCy) / kFy * d, d};
      double P[3];
      for (int i = 0; i < 3; ++i) P[i] = T[4 * i] * X[0] + T[4 * i + 1] * X[1] + T[4 * i + 2] * X[2] + T[4 * i + 3];
      const double u = kFx * P[0] / P[2] + kCx, v = kFy * P[1] / P[2] + kCy;
      // Stay away from the image border, where float and double may disagree on inside/outside.
      if (P[2] <= 0 || u < 0.01 || v < 0.01 || u > kW - 1.01 || v > kH - 1.01) continue;
      const int u0 = int(u), v0 = int(v);
      const double au = u - u0, av = v - v0;
      auto bil = [&](const std::vector<float>& m) {
        return (m[v0 * kW + u0] * (1 - au) + m[v0 * kW + u0 + 1] * au) * (1 - av) +
               (m[(v0 + 1) * kW + u0] * (1 - au) + m[(v0 + 1) * kW + u0 + 1] * au) * av;
      };
      const double dp = bil(prev.depth), gp = bil(prev.grey);
      const double dd = std::fabs(P[2] - dp) / (P[2] + dp);
      const double e = std::fabs(cur.grey[y * kW + x] - gp);
      ASSERT_NEAR(c.confidence[y * kW + x], 1.0 - dd, 2e-5) << x << "," << y;
      ++compared;
      valid += 1;
      photo += e;
      dsum += dd;
      if (dd < 0.15) score += std::max(0.0, 1.0 - e / 0.1);
    }
  EXPECT_GT(compared, kW * kH * 8 / 10);
  EXPECT_NEAR(c.score.valid_fraction, valid / (kW * kH), 0.01);
  EXPECT_NEAR(c.score.quality, score / (kW * kH), 0.01);
  EXPECT_NEAR(c.score.photometric, photo / valid, 1e-3);
  EXPECT_NEAR(c.score.ddiff, dsum / valid, 1e-3);
}

TEST(SelfCheckKernel, RowRangesGiveIdenticalResults) {
  const View& cur = sequence()[6];
  const View& prev = sequence()[5];
  const std::array<float, 12> T = relative(camera_at(5), camera_at(6));
  const Check whole = run_check(cur.grey, cur.depth, prev.grey, prev.depth, T);
  std::vector<float> conf(std::size_t(kW) * kH);
  std::vector<double> stats(std::size_t(kH) * k::kSelfCheckRowStats);
  k::SelfCheckArgs a;
  a.depth = cur.depth.data();
  a.prev_depth = prev.depth.data();
  a.grey = cur.grey.data();
  a.prev_grey = prev.grey.data();
  a.width = kW;
  a.height = kH;
  a.fx = kFx;
  a.fy = kFy;
  a.cx = kCx;
  a.cy = kCy;
  std::copy(T.begin(), T.end(), a.pose);
  a.confidence = conf.data();
  a.row_stats = stats.data();
  for (int y = kH - 1; y >= 0; y -= 3) k::self_check_rows(a, std::max(0, y - 2), y + 1);
  EXPECT_EQ(conf, whole.confidence);
  const k::SelfCheckScore s = k::self_check_reduce(stats.data(), kW, kH);
  EXPECT_EQ(s.quality, whole.score.quality);
  EXPECT_EQ(s.photometric, whole.score.photometric);
}

// The self-check's promise at kernel level: ground-truth depth and pose score high on clean
// pairs, lower on blurred, occluded and dropped frames.
TEST(SelfCheckKernel, GroundTruthScoresDropOnCorruptedFrames) {
  const auto& seq = sequence();
  std::printf("frame  clean  blur   occl   drop   (quality; ground-truth depth and pose)\n");
  for (int t = 2; t < static_cast<int>(seq.size()); ++t) {
    const View& cur = seq[t];
    const View& prev = seq[t - 1];
    const std::array<float, 12> T = relative(camera_at(t - 1), camera_at(t));
    const Check clean = run_check(cur.grey, cur.depth, prev.grey, prev.depth, T);
    const Check blur = run_check(box_blur(cur.grey, 2), cur.depth, prev.grey, prev.depth, T);
    std::vector<float> og = cur.grey, od = cur.depth;
    for (int y = kH / 4; y < kH * 3 / 4; ++y)
      for (int x = kW / 4; x < kW * 3 / 4; ++x) {
        og[y * kW + x] = 0.5f;
        od[y * kW + x] = 0.4f;
      }
    const Check occl = run_check(og, od, prev.grey, prev.depth, T);
    const Check drop = run_check(cur.grey, cur.depth, seq[t - 2].grey, seq[t - 2].depth, T);
    std::printf("%5d  %.3f  %.3f  %.3f  %.3f   photometric %.4f %.4f %.4f %.4f\n", t, clean.score.quality,
                blur.score.quality, occl.score.quality, drop.score.quality, clean.score.photometric,
                blur.score.photometric, occl.score.photometric, drop.score.photometric);
    EXPECT_GT(clean.score.quality, 0.75f) << "frame " << t;
    EXPECT_GT(clean.score.valid_fraction, 0.95f) << "frame " << t;
    EXPECT_LT(blur.score.quality, clean.score.quality - 0.05f) << "frame " << t;
    EXPECT_LT(occl.score.quality, clean.score.quality - 0.15f) << "frame " << t;
    EXPECT_LT(drop.score.quality, clean.score.quality - 0.1f) << "frame " << t;
    // The photometric term sees blur and drops, the geometric term the occluder.
    EXPECT_GT(blur.score.photometric, clean.score.photometric);
    EXPECT_GT(drop.score.photometric, clean.score.photometric);
    EXPECT_LT(occl.score.consistent_fraction, 0.85f);
  }
}

// Cost of the kernels at the bundled model's resolution (reported in docs/EVALUATION.md).
TEST(SelfCheckKernel, CostAt160x128) {
  const View& cur = sequence()[6];
  const View& prev = sequence()[5];
  const std::array<float, 12> T = relative(camera_at(5), camera_at(6));
  std::vector<float> grey(std::size_t(kW) * kH), conf(grey.size());
  std::vector<double> stats(std::size_t(kH) * k::kSelfCheckRowStats);
  k::SelfCheckArgs a;
  a.depth = cur.depth.data();
  a.prev_depth = prev.depth.data();
  a.grey = cur.grey.data();
  a.prev_grey = prev.grey.data();
  a.width = kW;
  a.height = kH;
  a.fx = kFx;
  a.fy = kFy;
  a.cx = kCx;
  a.cy = kCy;
  std::copy(T.begin(), T.end(), a.pose);
  a.confidence = conf.data();
  a.row_stats = stats.data();
  const int reps = 200;
  double best = 1e30;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    k::image_to_grey(cur.rgb.data(), kW, kH, 3 * kW, false, grey.data(), kW, kH, 0, kH);
    k::self_check_rows(a, 0, kH);
    volatile float q = k::self_check_reduce(stats.data(), kW, kH).quality;
    (void)q;
    best = std::min(best, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::printf("self-check kernels at %dx%d, one thread: %.3f ms (best of %d)\n", kW, kH, best, reps);
  EXPECT_LT(best, 50.0);
}

// ---- session tests --------------------------------------------------------------------------

struct Fixture {
  ModelHandle model;
  int w = golden().width, h = golden().height;
  explicit Fixture(std::size_t c = 0) {
    EXPECT_EQ(dvo_model_open_file(golden().cases[c].model_path.c_str(), &model.m), DVO_OK) << dvo_last_error();
  }
  dvo_session_options on(int threads = 2) const {
    dvo_session_options o = dvo_session_default_options();
    o.num_threads = threads;
    o.self_check = 1;
    o.fx = o.fy = 0.8f * w;
    o.cx = 0.5f * w - 0.5f;
    o.cy = 0.5f * h - 0.5f;
    return o;
  }
  std::vector<dvo_image> stream() const {
    const auto& f = golden().frames;
    std::vector<dvo_image> out;
    for (std::size_t i : {0, 1, 2, 1, 0}) out.push_back(image_of(f[i], w, h));
    return out;
  }
};

struct Out {
  std::vector<float> depth, conf;
  std::vector<float> pose6;
  float quality;
};

Out capture(const dvo_frame_result& r) {
  Out o;
  const std::size_t n = std::size_t(r.depth_width) * r.depth_height;
  o.depth.assign(r.depth, r.depth + n);
  if (r.confidence) o.conf.assign(r.confidence, r.confidence + n);
  o.pose6.assign(r.pose6, r.pose6 + 6);
  o.quality = r.quality;
  return o;
}

TEST(SelfCheckSession, OffByDefaultAndChangesNothing) {
  Fixture fx;
  const dvo_session_options d = dvo_session_default_options();
  EXPECT_EQ(d.self_check, 0);
  EXPECT_EQ(d.fx, 0.0f);
  EXPECT_EQ(d.cy, 0.0f);
  // Intrinsics alone (self-check off) change no memory.
  dvo_session_options with_k = d;
  with_k.fx = with_k.fy = 50;
  dvo_arena_info a, b;
  ASSERT_EQ(dvo_session_arena_size(fx.model.m, &d, &a), DVO_OK);
  ASSERT_EQ(dvo_session_arena_size(fx.model.m, &with_k, &b), DVO_OK);
  EXPECT_EQ(a.arena_bytes, b.arena_bytes);
  EXPECT_EQ(a.num_buffers, b.num_buffers);
  // Off: no confidence, quality -1; on: the same depth and pose bit for bit.
  SessionHandle off, on;
  ASSERT_EQ(dvo_session_create(fx.model.m, &d, &off.s), DVO_OK);
  const dvo_session_options o = fx.on();
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &on.s), DVO_OK) << dvo_last_error();
  int i = 0;
  for (const dvo_image& img : fx.stream()) {
    dvo_frame_result r1, r2;
    ASSERT_EQ(dvo_session_push_frame(off.s, &img, &r1), DVO_OK);
    EXPECT_EQ(r1.confidence, nullptr);
    EXPECT_EQ(r1.quality, -1.0f);
    const Out a1 = capture(r1);
    ASSERT_EQ(dvo_session_push_frame(on.s, &img, &r2), DVO_OK);
    const Out a2 = capture(r2);
    EXPECT_EQ(a1.depth, a2.depth) << "frame " << i;
    EXPECT_EQ(a1.pose6, a2.pose6) << "frame " << i;
    ASSERT_NE(r2.confidence, nullptr);
    if (i == 0) {
      EXPECT_EQ(r2.quality, -1.0f) << "the first frame has nothing to be checked against";
      for (float c : a2.conf) ASSERT_EQ(c, 0.0f);
    } else {
      EXPECT_GE(r2.quality, 0.0f);
      EXPECT_LE(r2.quality, 1.0f);
      for (float c : a2.conf) ASSERT_TRUE(c >= 0.0f && c <= 1.0f) << c;
    }
    ++i;
  }
}

TEST(SelfCheckSession, ItsBuffersArePlanned) {
  Fixture fx;
  const dvo_session_options d = dvo_session_default_options();
  const dvo_session_options o = fx.on();
  dvo_arena_info off, on;
  ASSERT_EQ(dvo_session_arena_size(fx.model.m, &d, &off), DVO_OK);
  ASSERT_EQ(dvo_session_arena_size(fx.model.m, &o, &on), DVO_OK) << dvo_last_error();
  auto al = [](std::size_t n) { return (n + DVO_ALIGNMENT - 1) / DVO_ALIGNMENT * DVO_ALIGNMENT; };
  const std::size_t map = al(std::size_t(fx.w) * fx.h * sizeof(float));
  // grey x2, previous depth, confidence, score: persistent; the row sums: scratch.
  EXPECT_EQ(on.persistent_bytes, off.persistent_bytes + 4 * map + al(8 * sizeof(float)));
  EXPECT_EQ(on.num_buffers, off.num_buffers + 6);
  EXPECT_GE(on.arena_bytes, off.arena_bytes + 4 * map);
  EXPECT_GE(on.arena_bytes, on.lower_bound_bytes);
}

TEST(SelfCheckSession, RefusesMissingIntrinsicsClearly) {
  Fixture fx;
  dvo_session_options o = fx.on();
  o.fx = 0;
  SessionHandle s;
  EXPECT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(s.s, nullptr);
  EXPECT_NE(std::strstr(dvo_last_error(), "intrinsics"), nullptr) << dvo_last_error();
  dvo_arena_info info;
  EXPECT_EQ(dvo_session_arena_size(fx.model.m, &o, &info), DVO_ERROR_INVALID_ARGUMENT);
  o = fx.on();
  o.fy = -1;
  EXPECT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_ERROR_INVALID_ARGUMENT);
  o = fx.on();
  o.cx = std::nanf("");
  EXPECT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_ERROR_INVALID_ARGUMENT);
  o = fx.on();
  o.self_check = 2;
  EXPECT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_NE(std::strstr(dvo_last_error(), "self_check"), nullptr) << dvo_last_error();
}

TEST(SelfCheckSession, NoHeapAllocationPerFrame) {
  for (std::size_t c = 0; c < golden().cases.size(); ++c) {
    Fixture fx(c);
    for (int threads : {1, 2}) {
      const dvo_session_options o = fx.on(threads);
      SessionHandle s;
      ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
      const std::vector<dvo_image> images = fx.stream();
      dvo_frame_result r;
      start_counting_allocations();
      for (const dvo_image& img : images) ASSERT_EQ(dvo_session_push_frame(s.s, &img, &r), DVO_OK);
      ASSERT_EQ(dvo_session_reset(s.s), DVO_OK);
      ASSERT_EQ(dvo_session_push_frame(s.s, &images[0], &r), DVO_OK);
      EXPECT_EQ(stop_counting_allocations(), 0u) << golden().cases[c].name << ", " << threads << " threads";
    }
  }
}

TEST(SelfCheckSession, ArenaReportedIsArenaUsed) {
  for (std::size_t c = 0; c < golden().cases.size(); ++c) {
    Fixture fx(c);
    const dvo_session_options o = fx.on();
    dvo_arena_info info;
    ASSERT_EQ(dvo_session_arena_size(fx.model.m, &o, &info), DVO_OK);
    constexpr std::size_t kGuard = 4096;
    AlignedBytes mem = aligned_copy(std::vector<uint8_t>(info.arena_bytes + 2 * kGuard, 0xA5).data(),
                                    info.arena_bytes + 2 * kGuard);
    dvo_session_options with_arena = o;
    with_arena.arena = mem.get() + kGuard;
    with_arena.arena_size = info.arena_bytes;
    SessionHandle s, own;
    ASSERT_EQ(dvo_session_create(fx.model.m, &with_arena, &s.s), DVO_OK) << dvo_last_error();
    ASSERT_EQ(dvo_session_create(fx.model.m, &o, &own.s), DVO_OK);
    for (const dvo_image& img : fx.stream()) {
      dvo_frame_result a, b;
      ASSERT_EQ(dvo_session_push_frame(s.s, &img, &a), DVO_OK);
      const uint8_t* conf = reinterpret_cast<const uint8_t*>(a.confidence);
      EXPECT_GE(conf, mem.get() + kGuard);
      EXPECT_LT(conf, mem.get() + kGuard + info.arena_bytes);
      const Out oa = capture(a);
      ASSERT_EQ(dvo_session_push_frame(own.s, &img, &b), DVO_OK);
      const Out ob = capture(b);
      EXPECT_EQ(oa.depth, ob.depth);
      EXPECT_EQ(oa.conf, ob.conf);
      EXPECT_EQ(oa.quality, ob.quality);
    }
    for (std::size_t i = 0; i < kGuard; ++i) {
      ASSERT_EQ(mem.get()[i], 0xA5) << "write before the arena at " << i;
      ASSERT_EQ(mem.get()[kGuard + info.arena_bytes + i], 0xA5) << "write past the arena at " << i;
    }
    dvo_session_stats st;
    ASSERT_EQ(dvo_session_get_stats(s.s, &st), DVO_OK);
    EXPECT_EQ(st.arena_bytes, info.arena_bytes);
    with_arena.arena_size = info.arena_bytes - 1;
    SessionHandle small;
    EXPECT_EQ(dvo_session_create(fx.model.m, &with_arena, &small.s), DVO_ERROR_BUFFER_TOO_SMALL);
  }
}

TEST(SelfCheckSession, OneAndTwoThreadsGiveIdenticalResults) {
  Fixture fx;
  std::vector<Out> results[2];
  for (int t = 0; t < 2; ++t) {
    const dvo_session_options o = fx.on(t + 1);
    SessionHandle s;
    ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
    for (const dvo_image& img : fx.stream()) {
      dvo_frame_result r;
      ASSERT_EQ(dvo_session_push_frame(s.s, &img, &r), DVO_OK);
      results[t].push_back(capture(r));
    }
  }
  for (std::size_t i = 0; i < results[0].size(); ++i) {
    EXPECT_EQ(results[0][i].conf, results[1][i].conf) << "frame " << i;
    EXPECT_EQ(results[0][i].quality, results[1][i].quality) << "frame " << i;
  }
}

TEST(SelfCheckSession, ResetForgetsThePreviousFrame) {
  Fixture fx;
  const dvo_session_options o = fx.on();
  SessionHandle s;
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
  const auto images = fx.stream();
  dvo_frame_result r;
  ASSERT_EQ(dvo_session_push_frame(s.s, &images[0], &r), DVO_OK);
  ASSERT_EQ(dvo_session_push_frame(s.s, &images[1], &r), DVO_OK);
  const float q1 = r.quality;
  EXPECT_GE(q1, 0.0f);
  ASSERT_EQ(dvo_session_reset(s.s), DVO_OK);
  ASSERT_EQ(dvo_session_push_frame(s.s, &images[0], &r), DVO_OK);
  EXPECT_EQ(r.quality, -1.0f);
  ASSERT_EQ(dvo_session_push_frame(s.s, &images[1], &r), DVO_OK);
  EXPECT_EQ(r.quality, q1) << "the same pair after a reset scores the same";
  // A refused frame (wrong size) changes nothing either.
  const dvo_image bad{images[0].data, fx.w - 1, fx.h, images[0].stride_bytes};
  dvo_frame_result rb;
  EXPECT_EQ(dvo_session_push_frame(s.s, &bad, &rb), DVO_ERROR_INVALID_ARGUMENT);
  ASSERT_EQ(dvo_session_reset(s.s), DVO_OK);
}

TEST(SelfCheckSession, WorksOnResizedInput) {
  Fixture fx;
  const int w = fx.w, h = fx.h;
  std::vector<uint8_t> big[2];
  for (int f = 0; f < 2; ++f) {
    big[f].resize(std::size_t(4) * w * h * 3);
    const std::vector<uint8_t>& src = golden().frames[f];
    for (int y = 0; y < 2 * h; ++y)
      for (int x = 0; x < 2 * w; ++x)
        for (int c = 0; c < 3; ++c)
          big[f][(std::size_t(y) * 2 * w + x) * 3 + c] = src[(std::size_t(y / 2) * w + x / 2) * 3 + c];
  }
  dvo_session_options o = fx.on();
  SessionHandle plain, resized;
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &plain.s), DVO_OK);
  o.input_width = 2 * w;
  o.input_height = 2 * h;
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &resized.s), DVO_OK);
  Out a, b;
  for (int f = 0; f < 2; ++f) {
    const dvo_image ip = image_of(golden().frames[f], w, h), ir = image_of(big[f], 2 * w, 2 * h);
    dvo_frame_result ra, rb;
    ASSERT_EQ(dvo_session_push_frame(plain.s, &ip, &ra), DVO_OK);
    a = capture(ra);
    ASSERT_EQ(dvo_session_push_frame(resized.s, &ir, &rb), DVO_OK);
    b = capture(rb);
  }
  EXPECT_NEAR(a.quality, b.quality, 1e-3f);
  EXPECT_LE(rel_l2(b.conf.data(), a.conf.data(), a.conf.size()), 1e-3);
}

}  // namespace
}  // namespace dvo_test
