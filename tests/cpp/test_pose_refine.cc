// Photometric pose refinement (options.pose_refine; docs/API.md).
//
// Kernel level, with ground truth (the ray-cast room of room_scene.h: exact depth and poses):
// the normal equations' gradient is the cost's derivative (central differences through
// pose_refine_apply), Gauss-Newton driven by the kernels from a perturbed start lands on the true
// motion and stays there when started on it; the pyramid, gradients, solve and axis-angle against
// direct computations, odd sizes and row splits included.
//
// Session level: off by default and bit-identical depth when on; the refined pose differs from
// the head's after the first frame and is the identity on it; bad options are refused clearly;
// no heap allocation per frame; 1 and 2 threads bit-identical; the arena reported is the arena used.
// The runtime against the Python reference: tests/python/test_pose_refine.py.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstring>
#include <random>
#include <vector>

#include "alloc_counter.h"
#include "dvo/kernels/reference.h"
#include "room_scene.h"
#include "test_util.h"

namespace dvo_test {
namespace {

namespace k = dvo::kernels::ref;
using namespace room;

struct Frame {  // one pyramid level of a (current, previous) pair
  std::vector<float> grey, prev_grey, depth, gx, gy;
  int w = 0, h = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
};

Frame full_level(const View& cur, const View& prev) {
  Frame f{cur.grey, prev.grey, cur.depth, {}, {}, kW, kH, kFx, kFy, kCx, kCy};
  f.gx.resize(f.grey.size());
  f.gy.resize(f.grey.size());
  k::image_gradients(f.prev_grey.data(), kW, kH, f.gx.data(), f.gy.data(), 0, kH);
  return f;
}

Frame half_level(const Frame& f) {
  Frame h;
  h.w = f.w / 2;
  h.h = f.h / 2;
  for (auto [src, dst] : {std::pair{&f.grey, &h.grey}, {&f.prev_grey, &h.prev_grey}, {&f.depth, &h.depth}}) {
    dst->resize(std::size_t(h.w) * h.h);
    k::downsample2x2(src->data(), f.w, f.h, dst->data(), 0, h.h);
  }
  h.gx.resize(h.grey.size());
  h.gy.resize(h.grey.size());
  k::image_gradients(h.prev_grey.data(), h.w, h.h, h.gx.data(), h.gy.data(), 0, h.h);
  h.fx = f.fx / 2;
  h.fy = f.fy / 2;
  h.cx = (f.cx + 0.5) / 2 - 0.5;
  h.cy = (f.cy + 0.5) / 2 - 0.5;
  return h;
}

k::PoseRefineSums sums_at(const Frame& f, const double pose[12], int split = -1) {
  std::vector<double> stats(std::size_t(f.h) * k::kPoseRefineRowStats, -1.0);
  k::PoseRefineArgs a;
  a.grey = f.grey.data();
  a.prev_grey = f.prev_grey.data();
  a.prev_grad_x = f.gx.data();
  a.prev_grad_y = f.gy.data();
  a.depth = f.depth.data();
  a.width = f.w;
  a.height = f.h;
  a.fx = f.fx;
  a.fy = f.fy;
  a.cx = f.cx;
  a.cy = f.cy;
  std::memcpy(a.pose, pose, sizeof(a.pose));
  a.row_stats = stats.data();
  if (split < 0) {
    k::pose_refine_rows(a, 0, f.h);
  } else {
    k::pose_refine_rows(a, split, f.h);
    k::pose_refine_rows(a, 0, split);
  }
  return k::pose_refine_reduce(stats.data(), f.h);
}

// The stage's loop (runtime/src/stages/pose_refine.cc), driven here by the kernels alone.
void gauss_newton(const Frame& f, double pose[12]) {
  double best[12];
  double best_cost = 1e300;
  for (int it = 0; it <= k::kPoseRefineIterations; ++it) {
    const k::PoseRefineSums s = sums_at(f, pose);
    ASSERT_GE(s.valid, k::kPoseRefineMinValid * f.w * f.h);
    if (s.cost / s.valid > best_cost) break;
    std::memcpy(best, pose, sizeof(best));
    best_cost = s.cost / s.valid;
    double step[6];
    if (it == k::kPoseRefineIterations || !k::pose_refine_step(s, step)) break;
    k::pose_refine_apply(step, pose);
  }
  std::memcpy(pose, best, sizeof(best));
}

std::array<double, 12> to_double(const std::array<float, 12>& T) {
  std::array<double, 12> out{};
  for (int i = 0; i < 12; ++i) out[i] = T[i];
  return out;
}

// Rotation angle (degrees) of R_a^T R_b and |t_a - t_b|.
double rotation_error_deg(const double* a, const double* b) {
  double tr = 0;
  for (int i = 0; i < 3; ++i)
    for (int l = 0; l < 3; ++l) tr += a[4 * l + i] * b[4 * l + i];
  return std::acos(std::clamp(0.5 * (tr - 1.0), -1.0, 1.0)) * 180.0 / M_PI;
}
double translation_error(const double* a, const double* b) {
  return std::sqrt(std::pow(a[3] - b[3], 2) + std::pow(a[7] - b[7], 2) + std::pow(a[11] - b[11], 2));
}
double translation_norm(const double* a) { return std::sqrt(a[3] * a[3] + a[7] * a[7] + a[11] * a[11]); }

// The true T_prev_cur of frames (t - 1, t), moved by a rotation of about 0.8 deg and a translation
// error of about half a step: a start as poor as the CPU-trained head's.
std::array<double, 12> perturbed(const std::array<double, 12>& truth) {
  std::array<double, 12> p = truth;
  const double step[6] = {0.006, -0.011, 0.004, 0.012, -0.006, 0.008};
  k::pose_refine_apply(step, p.data());
  return p;
}

TEST(PoseRefineKernel, GradientIsTheCostsDerivative) {
  // A smooth previous frame (its central differences are its derivative to well under 1 %), a
  // random current frame (residuals on both sides of the Huber threshold) and depth, an odd size,
  // and a forward motion that keeps every pixel's projection inside the previous frame, so the
  // valid set does not change under the finite differences.
  std::mt19937 rng(13);
  std::uniform_real_distribution<float> u(0.2f, 0.8f), d(1.5f, 3.0f);
  Frame f;
  f.w = 45;
  f.h = 33;
  f.fx = f.fy = 40;
  f.cx = 22;
  f.cy = 16;
  f.prev_grey.resize(std::size_t(f.w) * f.h);
  for (int y = 0; y < f.h; ++y)
    for (int x = 0; x < f.w; ++x)
      f.prev_grey[std::size_t(y) * f.w + x] =
          static_cast<float>(0.5 + 0.2 * std::sin(0.11 * x + 0.3) * std::cos(0.09 * y) + 0.1 * std::sin(0.04 * (x + 2 * y)));
  f.grey.resize(f.prev_grey.size());
  for (float& v : f.grey) v = u(rng);
  f.depth.resize(f.grey.size());
  for (float& v : f.depth) v = d(rng);
  f.gx.resize(f.grey.size());
  f.gy.resize(f.grey.size());
  k::image_gradients(f.prev_grey.data(), f.w, f.h, f.gx.data(), f.gy.data(), 0, f.h);
  double start[12] = {1, 0, 0, 0.01, 0, 1, 0, -0.005, 0, 0, 1, 0.4};
  const double tilt[6] = {0.002, -0.003, 0.001, 0, 0, 0};
  k::pose_refine_apply(tilt, start);
  const k::PoseRefineSums s = sums_at(f, start);
  ASSERT_EQ(s.valid, double(f.w) * f.h);
  double fd[6], diff2 = 0, norm2 = 0;
  for (int i = 0; i < 6; ++i) {
    const double eps = 1e-6;
    double plus[6] = {0}, minus[6] = {0};
    plus[i] = eps;
    minus[i] = -eps;
    double p[12], m[12];
    std::memcpy(p, start, sizeof(p));
    std::memcpy(m, start, sizeof(m));
    k::pose_refine_apply(plus, p);
    k::pose_refine_apply(minus, m);
    const k::PoseRefineSums sp = sums_at(f, p), sm = sums_at(f, m);
    ASSERT_EQ(sp.valid, s.valid);
    ASSERT_EQ(sm.valid, s.valid);
    fd[i] = (sp.cost - sm.cost) / (2 * eps);
    diff2 += (s.g[i] - fd[i]) * (s.g[i] - fd[i]);
    norm2 += fd[i] * fd[i];
  }
  // The gradient check on the whole vector (its smallest component is a near-cancellation).
  EXPECT_LT(std::sqrt(diff2 / norm2), 0.02);
  for (int i = 0; i < 6; ++i) {
    if (std::fabs(fd[i]) > 0.1 * std::sqrt(norm2)) {
      EXPECT_NEAR(s.g[i], fd[i], 0.02 * std::fabs(fd[i])) << i;
    }
  }
  // H is J^T W J: symmetric positive definite on a textured view.
  double step[6];
  EXPECT_TRUE(k::pose_refine_step(s, step));
}

TEST(PoseRefineKernel, RecoversTheTrueMotionFromAPoorStart) {
  const auto& seq = sequence();
  for (int t : {2, 6, 10}) {
    const std::array<double, 12> truth = to_double(relative(camera_at(t - 1), camera_at(t)));
    std::array<double, 12> pose = perturbed(truth);
    const double rot0 = rotation_error_deg(pose.data(), truth.data());
    const double tr0 = translation_error(pose.data(), truth.data());
    ASSERT_GT(rot0, 0.5);
    ASSERT_GT(tr0, 0.5 * translation_norm(truth.data()));
    const Frame full = full_level(seq[t], seq[t - 1]);
    gauss_newton(half_level(full), pose.data());
    gauss_newton(full, pose.data());
    EXPECT_LT(rotation_error_deg(pose.data(), truth.data()), 0.05) << "frame " << t;
    EXPECT_LT(translation_error(pose.data(), truth.data()), 0.1 * translation_norm(truth.data())) << "frame " << t;
  }
}

TEST(PoseRefineKernel, TheTruthIsAFixedPoint) {
  const auto& seq = sequence();
  const std::array<double, 12> truth = to_double(relative(camera_at(7), camera_at(8)));
  std::array<double, 12> pose = truth;
  gauss_newton(full_level(seq[8], seq[7]), pose.data());
  EXPECT_LT(rotation_error_deg(pose.data(), truth.data()), 0.01);
  EXPECT_LT(translation_error(pose.data(), truth.data()), 0.02 * translation_norm(truth.data()));
}

TEST(PoseRefineKernel, PyramidAndGradientsOnOddSizes) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(0.05f, 1.0f);
  for (const auto& size : {std::pair{37, 23}, {16, 9}, {5, 4}}) {
    const int w = size.first, h = size.second;  // named: lambdas below capture them
    std::vector<float> img(std::size_t(w) * h);
    for (float& v : img) v = u(rng);
    std::vector<float> half(std::size_t(w / 2) * (h / 2), -1.0f), gx(img.size(), -9.0f), gy(img.size(), -9.0f);
    k::downsample2x2(img.data(), w, h, half.data(), 0, h / 2);
    k::image_gradients(img.data(), w, h, gx.data(), gy.data(), 0, h);
    auto at = [&](int x, int y) { return img[std::size_t(std::clamp(y, 0, h - 1)) * w + std::clamp(x, 0, w - 1)]; };
    for (int y = 0; y < h / 2; ++y)
      for (int x = 0; x < w / 2; ++x) {
        const double mean = (double(at(2 * x, 2 * y)) + at(2 * x + 1, 2 * y) + at(2 * x, 2 * y + 1) +
                             at(2 * x + 1, 2 * y + 1)) / 4;
        EXPECT_NEAR(half[std::size_t(y) * (w / 2) + x], mean, 1e-6) << w << "x" << h;
      }
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        EXPECT_NEAR(gx[std::size_t(y) * w + x], 0.5 * (double(at(x + 1, y)) - at(x - 1, y)), 1e-6);
        EXPECT_NEAR(gy[std::size_t(y) * w + x], 0.5 * (double(at(x, y + 1)) - at(x, y - 1)), 1e-6);
      }
  }
}

TEST(PoseRefineKernel, RowSplitsGiveIdenticalSums) {
  // Random frames of an odd size: the sums do not depend on how the rows are shared out.
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.0f, 1.0f), d(1.0f, 4.0f);
  Frame f;
  f.w = 41;
  f.h = 27;
  f.fx = f.fy = 30;
  f.cx = 20;
  f.cy = 13;
  for (auto* v : {&f.grey, &f.prev_grey}) {
    v->resize(std::size_t(f.w) * f.h);
    for (float& x : *v) x = u(rng);
  }
  f.depth.resize(f.grey.size());
  for (float& x : f.depth) x = d(rng);
  f.gx.resize(f.grey.size());
  f.gy.resize(f.grey.size());
  k::image_gradients(f.prev_grey.data(), f.w, f.h, f.gx.data(), f.gy.data(), 0, f.h);
  double pose[12] = {1, 0, 0, 0.02, 0, 1, 0, -0.01, 0, 0, 1, 0.03};
  const double small[6] = {0.01, -0.02, 0.005, 0, 0, 0};
  k::pose_refine_apply(small, pose);
  const k::PoseRefineSums a = sums_at(f, pose), b = sums_at(f, pose, 13);
  EXPECT_GT(a.valid, 0.5 * f.w * f.h);
  EXPECT_GT(a.cost, 0.0);
  EXPECT_EQ(std::memcmp(&a, &b, sizeof(a)), 0);
}

TEST(PoseRefineKernel, StepSolvesTheDampedSystem) {
  std::mt19937 rng(3);
  std::normal_distribution<double> n(0.0, 1.0);
  k::PoseRefineSums s;
  double J[10][6];
  for (auto& row : J)
    for (double& v : row) v = n(rng);
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) {
      s.H[6 * i + j] = 0;
      for (const auto& row : J) s.H[6 * i + j] += row[i] * row[j];
    }
  for (double& g : s.g) g = n(rng);
  double step[6];
  ASSERT_TRUE(k::pose_refine_step(s, step));
  for (int i = 0; i < 6; ++i) {
    double r = s.g[i];
    for (int j = 0; j < 6; ++j) r += (s.H[6 * i + j] + (i == j ? k::kPoseRefineDamping * s.H[6 * i + i] : 0)) * step[j];
    EXPECT_NEAR(r, 0.0, 1e-9) << i;
  }
  k::PoseRefineSums zero;  // no texture: nothing to solve
  EXPECT_FALSE(k::pose_refine_step(zero, step));
}

TEST(PoseRefineKernel, AxisAngleInvertsTheUpdate) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int trial = 0; trial < 50; ++trial) {
    double w[3] = {u(rng), u(rng), u(rng)};
    const double scale = (trial % 5 == 0 ? 1e-6 : 1.7) / std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    for (double& v : w) v *= scale * std::fabs(u(rng));
    const double step[6] = {w[0], w[1], w[2], 0.1, 0.2, 0.3};
    double T[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
    k::pose_refine_apply(step, T);
    EXPECT_NEAR(T[3], 0.1, 1e-15);
    double back[3];
    k::matrix_to_axis_angle(T, back);
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(back[i], w[i], 1e-12) << trial;
  }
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
    o.pose_refine = 1;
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

TEST(PoseRefineSession, OffByDefaultOnKeepsTheDepthAndMovesThePose) {
  Fixture fx;
  const dvo_session_options d = dvo_session_default_options();
  EXPECT_EQ(d.pose_refine, 0);
  SessionHandle off, on;
  ASSERT_EQ(dvo_session_create(fx.model.m, &d, &off.s), DVO_OK);
  const dvo_session_options o = fx.on();
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &on.s), DVO_OK) << dvo_last_error();
  int i = 0, moved = 0;
  for (const dvo_image& img : fx.stream()) {
    dvo_frame_result a, b;
    ASSERT_EQ(dvo_session_push_frame(off.s, &img, &a), DVO_OK);
    const std::vector<float> depth_off(a.depth, a.depth + std::size_t(a.depth_width) * a.depth_height);
    const std::vector<float> pose_off(a.pose6, a.pose6 + 6);
    ASSERT_EQ(dvo_session_push_frame(on.s, &img, &b), DVO_OK);
    EXPECT_EQ(depth_off, std::vector<float>(b.depth, b.depth + depth_off.size())) << "frame " << i;
    if (i == 0) {
      for (int j = 0; j < 6; ++j) EXPECT_EQ(b.pose6[j], 0.0f);
      for (int j = 0; j < 16; ++j) EXPECT_EQ(b.pose[j], (j % 5 == 0) ? 1.0f : 0.0f);
    } else {
      moved += std::vector<float>(b.pose6, b.pose6 + 6) != pose_off;
      // pose and pose6 describe one motion
      float M[12];
      k::pose6_to_matrix(b.pose6, M);
      for (int j = 0; j < 12; ++j) EXPECT_NEAR(M[j], b.pose[j], 1e-5) << "frame " << i;
      EXPECT_EQ(b.pose[15], 1.0f);
    }
    ++i;
  }
  EXPECT_EQ(moved, 4) << "the refinement changed no pose";
  dvo_session_stats st;
  ASSERT_EQ(dvo_session_get_stats(on.s, &st), DVO_OK);
  EXPECT_GT(st.last_pose_refine_ms, 0.0);
  ASSERT_EQ(dvo_session_get_stats(off.s, &st), DVO_OK);
  EXPECT_EQ(st.last_pose_refine_ms, 0.0);
}

TEST(PoseRefineSession, HostileFramesGiveFinitePoses) {
  // Flat, saturated, noise and a one-pixel checkerboard: no texture, no gradient, aliasing. The
  // refinement must keep the pose finite (a singular system keeps the head's pose).
  Fixture fx;
  const dvo_session_options o = fx.on(1);
  SessionHandle s;
  ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
  const std::size_t n = std::size_t(fx.w) * fx.h * 3;
  std::mt19937 rng(17);
  std::vector<std::vector<uint8_t>> frames = {std::vector<uint8_t>(n, 0), std::vector<uint8_t>(n, 255),
                                              std::vector<uint8_t>(n), std::vector<uint8_t>(n),
                                              std::vector<uint8_t>(n, 0)};
  for (uint8_t& v : frames[2]) v = static_cast<uint8_t>(rng());
  for (std::size_t i = 0; i < n; ++i) frames[3][i] = ((i / 3) % fx.w + (i / 3) / fx.w) % 2 ? 255 : 0;
  for (const auto& f : frames) {
    const dvo_image img = image_of(f, fx.w, fx.h);
    dvo_frame_result r;
    ASSERT_EQ(dvo_session_push_frame(s.s, &img, &r), DVO_OK);
    for (float v : r.pose) ASSERT_TRUE(std::isfinite(v));
    for (float v : r.pose6) ASSERT_TRUE(std::isfinite(v));
  }
}

TEST(PoseRefineSession, RefusesBadOptionsClearly) {
  Fixture fx;
  SessionHandle s;
  dvo_session_options o = fx.on();
  o.pose_refine = 2;
  EXPECT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_NE(std::strstr(dvo_last_error(), "pose_refine"), nullptr) << dvo_last_error();
  o = fx.on();
  o.fx = 0;
  EXPECT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_NE(std::strstr(dvo_last_error(), "pose_refine = 1 needs the camera intrinsics"), nullptr) << dvo_last_error();
  EXPECT_EQ(s.s, nullptr);
  o = fx.on();
  o.cy = std::nanf("");
  dvo_arena_info info;
  EXPECT_EQ(dvo_session_arena_size(fx.model.m, &o, &info), DVO_ERROR_INVALID_ARGUMENT);
}

TEST(PoseRefineSession, NoHeapAllocationPerFrameAndThreadsAgree) {
  for (std::size_t c = 0; c < golden().cases.size(); ++c) {
    Fixture fx(c);
    std::vector<std::array<float, 16>> poses[2];
    for (int threads : {1, 2}) {
      const dvo_session_options o = fx.on(threads);
      SessionHandle s;
      ASSERT_EQ(dvo_session_create(fx.model.m, &o, &s.s), DVO_OK);
      const std::vector<dvo_image> images = fx.stream();
      std::vector<std::array<float, 16>>& got = poses[threads - 1];
      got.resize(images.size() + 1);
      dvo_frame_result r;
      start_counting_allocations();
      for (std::size_t i = 0; i < images.size(); ++i) {
        ASSERT_EQ(dvo_session_push_frame(s.s, &images[i], &r), DVO_OK);
        std::memcpy(got[i].data(), r.pose, sizeof(r.pose));
      }
      ASSERT_EQ(dvo_session_reset(s.s), DVO_OK);
      ASSERT_EQ(dvo_session_push_frame(s.s, &images[0], &r), DVO_OK);
      std::memcpy(got.back().data(), r.pose, sizeof(r.pose));
      EXPECT_EQ(stop_counting_allocations(), 0u) << golden().cases[c].name << ", " << threads << " threads";
    }
    EXPECT_EQ(poses[0], poses[1]) << golden().cases[c].name;
  }
}

TEST(PoseRefineSession, ArenaReportedIsArenaUsed) {
  Fixture fx;
  const dvo_session_options o = fx.on();
  dvo_arena_info info, off;
  const dvo_session_options d = dvo_session_default_options();
  ASSERT_EQ(dvo_session_arena_size(fx.model.m, &o, &info), DVO_OK);
  ASSERT_EQ(dvo_session_arena_size(fx.model.m, &d, &off), DVO_OK);
  auto al = [](std::size_t n) { return (n + DVO_ALIGNMENT - 1) / DVO_ALIGNMENT * DVO_ALIGNMENT; };
  // the two grey copies, the previous step (13 doubles) and the confidence are persistent;
  // pyramid, gradients and row sums are scratch
  EXPECT_EQ(info.persistent_bytes, off.persistent_bytes + 2 * al(std::size_t(fx.w) * fx.h * sizeof(float)) +
                                       al(13 * sizeof(double)) + al(sizeof(float)));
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
    ASSERT_EQ(dvo_session_push_frame(own.s, &img, &b), DVO_OK);
    EXPECT_EQ(std::memcmp(a.pose, b.pose, sizeof(a.pose)), 0);
  }
  for (std::size_t i = 0; i < kGuard; ++i) {
    ASSERT_EQ(mem.get()[i], 0xA5) << "write before the arena";
    ASSERT_EQ(mem.get()[kGuard + info.arena_bytes + i], 0xA5) << "write past the arena";
  }
}

}  // namespace
}  // namespace dvo_test
