// Tests of the families' float ops (kernels/include/dvo/kernels/float_ops.h) against the reference
// kernels (kernels/reference/): attention, LayerNorm, GELU, the pose refinement's rows, on random
// non-zero data with odd sizes.
//
// Bounds (float_ops.h, docs/KERNELS.md "Float ops"):
//   LayerNorm  bit-identical to the reference.
//   Attention  |out - ref| <= 2e-5 * max|v| of the head: the scores are float dot products in
//              another order (error ~ head_dim * 2^-24 * |q||k| * scale, about 1e-6 for the unit-
//              scale data here, which exp turns into the same relative error of p), exp by a
//              polynomial (<= 2 ulp), the normaliser summed in float; a wrong, missing or doubled
//              key moves the output by about max|v| / n_keys (>= 1e-3 here), far outside.
//   GELU       |y - ref| <= 1e-6 * max(1, |x|): erf by A&S 7.1.26 (|error| <= 1.5e-7) plus float
//              rounding of x/2 (1 + erf).
//   pose_refine_rows  each pixel's terms as the reference's, the row's sums in another order:
//              within 1e-12 of the Cauchy-Schwarz scale of each sum (the test's comment).
// Each family also computes a row from its own query only: any split of the query rows gives
// identical bits, and out may alias q.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "dvo/kernels/float_ops.h"
#include "dvo/kernels/reference.h"

namespace dk = dvo::kernels;
using dk::Family;

namespace {

// Every family of the family table (kernels/dispatch.cc) that runs here, the reference aside: each
// has float ops of its own, so a new family is tested without editing this file.
std::vector<Family> tested_families() {
  std::vector<Family> v;
  for (Family f : dk::kAllFamilies)
    if (f != Family::kReference && dk::family_runs_here(f)) v.push_back(f);
  return v;
}

std::vector<float> random_vec(std::size_t n, std::mt19937& rng, float lo = -1.0f, float hi = 1.0f) {
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (float& x : v) {
    x = u(rng);
    if (x == 0.0f) x = 0.5f * hi;  // non-zero data
  }
  return v;
}

struct AttnCase {
  int n_q, n_keys, heads, head_dim, pad;  // pad: extra floats per row (ld > heads * head_dim)
};

struct AttnData {
  AttnCase c;
  std::vector<float> q, k, v;
  int ld() const { return c.heads * c.head_dim + c.pad; }
};

AttnData make_attention(const AttnCase& c, unsigned seed) {
  std::mt19937 rng(seed);
  AttnData d;
  d.c = c;
  d.q = random_vec(std::size_t(c.n_q) * d.ld(), rng);
  d.k = random_vec(std::size_t(c.n_keys) * d.ld(), rng);
  d.v = random_vec(std::size_t(c.n_keys) * d.ld(), rng);
  return d;
}

// Runs `ops` over every head on query ranges of `block` rows; returns out (ld columns, NaN where
// nothing is written, so stray writes outside the head's columns show up).
std::vector<float> run_attention(const dk::FloatOps& ops, const AttnData& d, int block, bool alias_q = false) {
  const AttnCase& c = d.c;
  std::vector<float> out(std::size_t(c.n_q) * d.ld(), std::nanf(""));
  std::vector<float> qcopy = d.q;
  if (alias_q) out = qcopy;
  dk::ref::AttentionArgs a;
  a.q = alias_q ? out.data() : qcopy.data();
  a.ldq = a.ldk = a.ldv = a.ldo = d.ld();
  a.k = d.k.data();
  a.v = d.v.data();
  a.out = out.data();
  a.n_keys = c.n_keys;
  a.head_dim = c.head_dim;
  a.scale = 1.0f / std::sqrt(float(c.head_dim));
  std::vector<float> scratch(ops.attention_scratch_floats(c.n_keys, c.head_dim) + 1, std::nanf(""));
  for (int h = 0; h < c.heads; ++h)
    for (int q0 = 0; q0 < c.n_q; q0 += block) ops.attention(a, h, q0, std::min(c.n_q, q0 + block), scratch.data());
  EXPECT_TRUE(std::isnan(scratch.back())) << "scratch overrun";
  return out;
}

const AttnCase kAttnCases[] = {
    {1, 1, 1, 1, 0},    {3, 5, 1, 3, 1},     {7, 17, 2, 8, 0},   {17, 33, 3, 12, 5},   {80, 80, 2, 24, 0},
    {5, 80, 2, 24, 3},  {33, 47, 1, 67, 2},  {64, 63, 4, 16, 0}, {320, 320, 2, 64, 0}, {96, 320, 3, 32, 7},
    {21, 130, 2, 40, 0}, {2, 961, 1, 64, 1},
};

std::string case_label(const AttnCase& c) {
  char b[96];
  std::snprintf(b, sizeof b, "n_q %d n_keys %d heads %d head_dim %d pad %d", c.n_q, c.n_keys, c.heads, c.head_dim,
                c.pad);
  return b;
}

class FloatOpsTest : public ::testing::TestWithParam<Family> {
 protected:
  const dk::FloatOps& ops() const { return dk::float_ops(GetParam()); }
};

std::string param_name(const ::testing::TestParamInfo<Family>& info) { return dk::family_name(info.param); }

TEST_P(FloatOpsTest, HasItsOwnTable) {
  // A family that runs here must not silently fall back to the reference float ops.
  EXPECT_STRNE(ops().name, "reference") << dk::family_name(GetParam());
  EXPECT_NE(ops().pose_refine_rows, &dk::ref::pose_refine_rows) << dk::family_name(GetParam());
  EXPECT_STREQ(dk::float_ops(Family::kReference).name, "reference");
}

TEST_P(FloatOpsTest, AttentionMatchesReference) {
  const dk::FloatOps& ref = dk::float_ops(Family::kReference);
  unsigned seed = 1;
  for (const AttnCase& c : kAttnCases) {
    const AttnData d = make_attention(c, seed++);
    const std::vector<float> want = run_attention(ref, d, c.n_q);
    const std::vector<float> got = run_attention(ops(), d, c.n_q);
    double worst = 0.0;
    for (int h = 0; h < c.heads; ++h) {
      float vmax = 0.0f;
      for (int t = 0; t < c.n_keys; ++t)
        for (int j = 0; j < c.head_dim; ++j) vmax = std::max(vmax, std::fabs(d.v[std::size_t(t) * d.ld() + h * c.head_dim + j]));
      for (int r = 0; r < c.n_q; ++r)
        for (int j = 0; j < c.head_dim; ++j) {
          const std::size_t i = std::size_t(r) * d.ld() + h * c.head_dim + j;
          ASSERT_FALSE(std::isnan(got[i])) << case_label(c) << " row " << r << " col " << j << " not written";
          const double err = std::fabs(double(got[i]) - want[i]) / vmax;
          worst = std::max(worst, err);
          ASSERT_LE(err, 2e-5) << case_label(c) << " head " << h << " row " << r << " col " << j << ": " << got[i]
                               << " vs " << want[i];
        }
    }
    for (int r = 0; r < c.n_q; ++r)  // the padding columns stay untouched
      for (int j = c.heads * c.head_dim; j < d.ld(); ++j) ASSERT_TRUE(std::isnan(got[std::size_t(r) * d.ld() + j]));
    std::printf("[ attention ] %s: max |out - ref| / max|v| = %.2e\n", case_label(c).c_str(), worst);
  }
}

TEST_P(FloatOpsTest, AttentionRowSplitsAndAliasingBitIdentical) {
  for (const AttnCase& c : kAttnCases) {
    const AttnData d = make_attention(c, 100 + c.n_q);
    const std::vector<float> whole = run_attention(ops(), d, c.n_q);
    for (int block : {1, 3, 4, 5, 16}) {
      const std::vector<float> split = run_attention(ops(), d, block);
      ASSERT_EQ(0, std::memcmp(whole.data(), split.data(), whole.size() * sizeof(float)))
          << case_label(c) << " block " << block;
    }
    // out == q (the runtime never does this today, but the contract allows it).
    const std::vector<float> aliased = run_attention(ops(), d, 5, /*alias_q=*/true);
    for (std::size_t i = 0; i < whole.size(); ++i) {
      if (std::isnan(whole[i])) continue;  // columns outside the heads keep q there
      ASSERT_EQ(whole[i], aliased[i]) << case_label(c) << " element " << i;
    }
  }
}

TEST_P(FloatOpsTest, AttentionPeakedAndFlatScores) {
  // Large score ranges (one key dominates; exp underflows for the rest) and all-equal scores.
  const dk::FloatOps& ref = dk::float_ops(Family::kReference);
  for (float qscale : {30.0f, 1e-3f}) {
    AttnData d = make_attention({9, 50, 1, 16, 0}, 7);
    for (float& x : d.q) x *= qscale;
    const std::vector<float> want = run_attention(ref, d, 9);
    const std::vector<float> got = run_attention(ops(), d, 9);
    for (std::size_t i = 0; i < want.size(); ++i) ASSERT_NEAR(got[i], want[i], 2e-5) << "q scale " << qscale << " element " << i;
  }
}

TEST_P(FloatOpsTest, LayerNormBitIdentical) {
  const dk::FloatOps& ref = dk::float_ops(Family::kReference);
  std::mt19937 rng(5);
  for (int dim : {1, 2, 3, 4, 5, 7, 24, 48, 67, 512, 768, 769}) {
    const int rows = 9, ld = dim + 3;
    std::vector<float> x = random_vec(std::size_t(rows) * ld, rng, -2.0f, 3.0f);
    for (int j = 0; j < dim; ++j) x[std::size_t(rows - 1) * ld + j] += 1000.0f;  // large offset, small spread
    const std::vector<float> gamma = random_vec(dim, rng, 0.5f, 1.5f), beta = random_vec(dim, rng);
    for (int variant = 0; variant < 4; ++variant) {
      const float* g = variant & 1 ? gamma.data() : nullptr;
      const float* b = variant & 2 ? beta.data() : nullptr;
      std::vector<float> want(x.size(), -7.0f), got(x.size(), -7.0f);
      ref.layer_norm(x.data(), ld, g, b, 1e-6f, want.data(), ld, dim, 0, rows);
      ops().layer_norm(x.data(), ld, g, b, 1e-6f, got.data(), ld, dim, 2, rows);
      ops().layer_norm(x.data(), ld, g, b, 1e-6f, got.data(), ld, dim, 0, 2);
      ASSERT_EQ(0, std::memcmp(want.data(), got.data(), want.size() * sizeof(float))) << "dim " << dim << " variant "
                                                                                      << variant;
      // In place (y == x).
      std::vector<float> inplace = x;
      ops().layer_norm(inplace.data(), ld, g, b, 1e-6f, inplace.data(), ld, dim, 0, rows);
      for (int r = 0; r < rows; ++r)
        for (int j = 0; j < dim; ++j) ASSERT_EQ(inplace[std::size_t(r) * ld + j], want[std::size_t(r) * ld + j]);
    }
  }
}

// The int8 convolution's input: the max and the integers equal the reference's, on odd channel
// counts, NaN, infinities, -0 and values on rounding ties, signed and ReLU'd.
TEST_P(FloatOpsTest, ConvInputQuantisationBitIdentical) {
  const dk::FloatOps& ref = dk::float_ops(Family::kReference);
  std::mt19937 rng(9);
  for (int in_c : {1, 3, 8, 13, 16, 33}) {
    const int pixels = 23, in_c_pad = (in_c + 15) / 16 * 16;
    std::vector<float> x = random_vec(std::size_t(pixels) * in_c, rng, -4.0f, 3.0f);
    x[0] = std::nanf("");
    x[x.size() / 2] = -0.0f;
    x[x.size() / 3] = std::numeric_limits<float>::infinity();
    for (std::size_t i = 5; i < x.size(); i += 11) x[i] = std::round(x[i] * 2.0f) * 0.5f;  // ties at inv = 1
    for (bool relu : {false, true}) {
      for (std::size_t end : {std::size_t(0), std::size_t(7), std::size_t(16), x.size()})
        ASSERT_EQ(ref.input_absmax(x.data(), 1, std::max<std::size_t>(end, 1), relu),
                  ops().input_absmax(x.data(), 1, std::max<std::size_t>(end, 1), relu))
            << "in_c " << in_c << " end " << end << " relu " << relu;
      for (float inv : {1.0f, 127.0f / 3.9f, 0.5f}) {
        std::vector<int8_t> want(std::size_t(pixels) * in_c_pad, 99), got(want.size(), 98);
        ref.quantize_input(x.data(), 0, pixels, in_c, in_c_pad, inv, relu, want.data());
        ops().quantize_input(x.data(), 0, 9, in_c, in_c_pad, inv, relu, got.data());
        ops().quantize_input(x.data(), 9, pixels, in_c, in_c_pad, inv, relu, got.data());
        ASSERT_EQ(want, got) << "in_c " << in_c << " inv " << inv << " relu " << relu;
      }
    }
  }
}

// The bilinear resize: the reference's bits on odd sizes and channel counts (tails of every SIMD
// width), up and down, both corner conventions, the same size (a copy), row splits.
TEST_P(FloatOpsTest, ResizeBilinearBitIdentical) {
  const dk::FloatOps& ref = dk::float_ops(Family::kReference);
  std::mt19937 rng(11);
  struct Size { int in_h, in_w, out_h, out_w; };
  for (const Size z : {Size{5, 7, 10, 14}, Size{4, 5, 13, 17}, Size{9, 11, 4, 6}, Size{6, 6, 6, 6}, Size{1, 3, 2, 5}}) {
    for (int ch : {1, 3, 8, 13, 24, 33}) {
      const std::vector<float> x = random_vec(std::size_t(z.in_h) * z.in_w * ch, rng, -3.0f, 3.0f);
      for (bool align : {false, true}) {
        std::vector<float> want(std::size_t(z.out_h) * z.out_w * ch, 7.0f), got(want.size(), 5.0f);
        ref.resize_bilinear(x.data(), z.in_h, z.in_w, ch, want.data(), z.out_h, z.out_w, align, 0, z.out_h);
        const int mid = z.out_h / 2;
        ops().resize_bilinear(x.data(), z.in_h, z.in_w, ch, got.data(), z.out_h, z.out_w, align, 0, mid);
        ops().resize_bilinear(x.data(), z.in_h, z.in_w, ch, got.data(), z.out_h, z.out_w, align, mid, z.out_h);
        ASSERT_EQ(std::memcmp(want.data(), got.data(), want.size() * sizeof(float)), 0)
            << z.in_h << "x" << z.in_w << " -> " << z.out_h << "x" << z.out_w << " ch " << ch << " align " << align;
      }
    }
  }
}

// The transposed convolution: the reference's bits for kernel == stride (the DPT head's k4s4 and
// k2s2: the family's own loop) and other shapes (the reference), odd widths (pixel tails), odd
// input channel counts (lane tails) and odd output channel counts, with and without bias, split rows.
TEST_P(FloatOpsTest, ConvTransposeBitIdentical) {
  const dk::FloatOps& ref = dk::float_ops(Family::kReference);
  std::mt19937 rng(13);
  struct Shape { int h, w, cin, cout, k, s; };
  for (const Shape z : {Shape{3, 5, 8, 6, 2, 2}, Shape{2, 7, 13, 5, 4, 4}, Shape{4, 3, 3, 1, 2, 2},
                        Shape{1, 9, 96, 7, 4, 4}, Shape{3, 4, 6, 5, 3, 2}, Shape{2, 2, 1, 3, 2, 2}}) {
    for (bool bias : {false, true}) {
      const std::vector<float> x = random_vec(std::size_t(z.h) * z.w * z.cin, rng, -2.0f, 2.0f);
      const std::vector<float> w = random_vec(std::size_t(z.k) * z.k * z.cout * z.cin, rng, -1.0f, 1.0f);
      const std::vector<float> b = random_vec(std::size_t(z.cout), rng, -1.0f, 1.0f);
      const int oh = dk::ref::conv_transpose2d_out_size(z.h, z.k, z.s), ow = dk::ref::conv_transpose2d_out_size(z.w, z.k, z.s);
      dk::ref::ConvTranspose2dArgs a;
      a.in = x.data();
      a.in_h = z.h;
      a.in_w = z.w;
      a.in_c = z.cin;
      a.w = w.data();
      a.bias = bias ? b.data() : nullptr;
      a.out_c = z.cout;
      a.kernel = z.k;
      a.stride = z.s;
      std::vector<float> want(std::size_t(oh) * ow * z.cout, 7.0f), got(want.size(), 5.0f);
      a.out = want.data();
      ref.conv_transpose(a, 0, oh);
      a.out = got.data();
      const int mid = oh / 2 + 1;
      ops().conv_transpose(a, 0, mid);
      ops().conv_transpose(a, mid, oh);
      ASSERT_EQ(std::memcmp(want.data(), got.data(), want.size() * sizeof(float)), 0)
          << z.h << "x" << z.w << " cin " << z.cin << " cout " << z.cout << " k" << z.k << " s" << z.s << " bias " << bias;
    }
  }
}

TEST_P(FloatOpsTest, GeluMatchesReference) {
  const dk::FloatOps& ref = dk::float_ops(Family::kReference);
  std::mt19937 rng(9);
  std::vector<float> x;
  for (int i = -40000; i <= 40000; ++i) x.push_back(i * 2.5e-4f);  // dense sweep of [-10, 10]
  for (float v : random_vec(1001, rng, -30.0f, 30.0f)) x.push_back(v);
  for (float v : {-1e30f, -88.0f, -9.5f, 1e-30f, -1e-30f, 5.0f, 88.0f, 1e30f}) x.push_back(v);
  for (std::size_t n : {x.size(), std::size_t(1), std::size_t(7), std::size_t(13)}) {
    std::vector<float> want(x.begin(), x.begin() + n), got = want;
    ref.gelu(want.data(), n);
    ops().gelu(got.data(), n);
    double worst = 0.0;
    for (std::size_t i = 0; i < n; ++i) {
      const double tol = 1e-6 * std::max(1.0, double(std::fabs(x[i])));
      const double err = std::fabs(double(got[i]) - want[i]);
      worst = std::max(worst, err / tol);
      ASSERT_LE(err, tol) << "x = " << x[i] << ": " << got[i] << " vs " << want[i];
    }
    if (n == x.size()) std::printf("[ gelu ] worst error / bound = %.3f over %zu inputs\n", worst, n);
  }
}

// A random pair for the pose refinement's rows: grey levels, the previous frame's gradients, a
// depth with near and far points, and a pose that moves some points out of the previous frame and
// some behind the camera, so every branch of the kernel is taken.
struct RefineCase {
  int w, h;
  std::vector<float> grey, prev_grey, gx, gy, depth;
  double pose[12];
};

RefineCase make_refine_case(int w, int h, unsigned seed) {
  std::mt19937 rng(seed);
  const std::size_t n = std::size_t(w) * h;
  RefineCase c{w, h, random_vec(n, rng, 0.05f, 0.95f), random_vec(n, rng, 0.05f, 0.95f), {}, {},
               random_vec(n, rng, 0.2f, 5.0f), {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0}};
  c.gx.resize(c.grey.size());
  c.gy.resize(c.grey.size());
  dk::ref::image_gradients(c.prev_grey.data(), w, h, c.gx.data(), c.gy.data(), 0, h);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  // A rotation of up to ~3 deg and a translation that pulls near points (depth < 0.3) behind.
  const double step[6] = {0.05 * u(rng), 0.05 * u(rng), 0.05 * u(rng), 0.1 * u(rng), 0.1 * u(rng), -0.3};
  dk::ref::pose_refine_apply(step, c.pose);
  return c;
}

std::vector<double> run_refine_rows(const dk::FloatOps& ops, const RefineCase& c, bool cost_only, int split) {
  std::vector<double> stats(std::size_t(c.h) * dk::ref::kPoseRefineRowStats, std::nan(""));
  dk::ref::PoseRefineArgs a;
  a.grey = c.grey.data();
  a.prev_grey = c.prev_grey.data();
  a.prev_grad_x = c.gx.data();
  a.prev_grad_y = c.gy.data();
  a.depth = c.depth.data();
  a.width = c.w;
  a.height = c.h;
  a.fx = 0.7 * c.w;
  a.fy = 0.7 * c.w;
  a.cx = 0.5 * (c.w - 1);
  a.cy = 0.5 * (c.h - 1);
  std::memcpy(a.pose, c.pose, sizeof(a.pose));
  a.row_stats = stats.data();
  a.cost_only = cost_only;
  ops.pose_refine_rows(a, split, c.h);
  ops.pose_refine_rows(a, 0, split);
  return stats;
}

// 64 and 128 wide: rows of whole blocks of the AVX2 rows (16 steps); 129: two and a partial.
constexpr int kRefineSizes[][2] = {{2, 2}, {3, 2}, {5, 3}, {4, 4}, {9, 7}, {37, 23}, {64, 16}, {81, 64}, {128, 16}, {129, 17}, {160, 128}};

TEST_P(FloatOpsTest, PoseRefineRowsMatchReference) {
  // Sums of w J_i J_j, w J_i r and the Huber cost in another order: by Cauchy-Schwarz (w >= 0,
  // w r^2 <= 2 cost) each is within n * eps of sqrt(H_ii H_jj), sqrt(2 cost H_ii) or itself, for
  // n <= 160 pixels a row about 2e-14; 1e-12 of that scale leaves 50x for the FMA's roundings. A
  // pixel dropped, doubled or sampled one tap off moves a sum by a whole term, far outside.
  const dk::FloatOps& ref = dk::float_ops(Family::kReference);
  constexpr int S = dk::ref::kPoseRefineRowStats;
  for (const auto& size : kRefineSizes) {
    const RefineCase c = make_refine_case(size[0], size[1], 100 + size[0]);
    const std::vector<double> want = run_refine_rows(ref, c, false, 0);
    const std::vector<double> got = run_refine_rows(ops(), c, false, c.h / 2);
    double valid = 0, inliers = 0;
    for (int y = 0; y < c.h; ++y) {
      const double* w = &want[std::size_t(y) * S];
      const double* g = &got[std::size_t(y) * S];
      double diag[6];  // H_ii: the upper triangle's rows start at 0, 6, 11, 15, 18, 20
      for (int i = 0, start = 0; i < 6; start += 6 - i, ++i) diag[i] = w[start];
      ASSERT_EQ(g[28], w[28]) << c.w << "x" << c.h << " row " << y << ": valid count";
      ASSERT_EQ(g[29], w[29]) << c.w << "x" << c.h << " row " << y << ": inlier count";
      ASSERT_LE(w[29], w[28]) << c.w << "x" << c.h << " row " << y << ": inliers are valid pixels";
      ASSERT_NEAR(g[27], w[27], 1e-12 * w[27]) << c.w << "x" << c.h << " row " << y << ": cost";
      for (int i = 0, k = 0; i < 6; ++i) {
        for (int j = i; j < 6; ++j, ++k)
          ASSERT_NEAR(g[k], w[k], 1e-12 * std::sqrt(diag[i] * diag[j]) + 1e-300)
              << c.w << "x" << c.h << " row " << y << " H " << i << j;
        ASSERT_NEAR(g[21 + i], w[21 + i], 1e-12 * std::sqrt(2 * w[27] * diag[i]) + 1e-300)
            << c.w << "x" << c.h << " row " << y << " g " << i;
      }
      valid += w[28];
      inliers += w[29];
    }
    if (c.w * c.h >= 100) {  // both sides of every validity test were taken
      EXPECT_GT(valid, 0.3 * c.w * c.h) << c.w << "x" << c.h;
      EXPECT_LT(valid, c.w * c.h) << c.w << "x" << c.h;
      EXPECT_GT(inliers, 0) << c.w << "x" << c.h;
      EXPECT_LT(inliers, valid) << c.w << "x" << c.h << ": both sides of the Huber threshold";
    }
  }
}

TEST_P(FloatOpsTest, PoseRefineRowsSplitsAndCostOnly) {
  // A row's sums depend on that row only (any row split, any thread: the same bits), and the
  // cost-only pass gives the full pass's cost and count bit for bit with H and g zero.
  constexpr int S = dk::ref::kPoseRefineRowStats;
  for (const auto& size : kRefineSizes) {
    const RefineCase c = make_refine_case(size[0], size[1], 200 + size[1]);
    const std::vector<double> whole = run_refine_rows(ops(), c, false, 0);
    for (int split : {1, c.h / 3, c.h - 1}) {
      const std::vector<double> parts = run_refine_rows(ops(), c, false, split);
      ASSERT_EQ(0, std::memcmp(whole.data(), parts.data(), whole.size() * sizeof(double))) << c.w << "x" << c.h;
    }
    for (const dk::FloatOps* table : {&ops(), &dk::float_ops(Family::kReference)}) {
      const std::vector<double> full = run_refine_rows(*table, c, false, 0);
      const std::vector<double> cost = run_refine_rows(*table, c, true, c.h / 2);
      for (int y = 0; y < c.h; ++y) {
        for (int k = 0; k < 27; ++k) ASSERT_EQ(cost[std::size_t(y) * S + k], 0.0) << table->name << " row " << y;
        ASSERT_EQ(cost[std::size_t(y) * S + 27], full[std::size_t(y) * S + 27]) << table->name << " row " << y;
        ASSERT_EQ(cost[std::size_t(y) * S + 28], full[std::size_t(y) * S + 28]) << table->name << " row " << y;
      }
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Families, FloatOpsTest, ::testing::ValuesIn(tested_families()), param_name);
GTEST_ALLOW_UNINSTANTIATED_PARAMETERIZED_TEST(FloatOpsTest);

TEST(FloatOps, FamiliesTestedHere) {
  // Fails on an x86-64 / aarch64 machine where no SIMD family runs: the tests above would be empty.
  std::string ran;
  for (Family f : tested_families()) ran += std::string(" ") + dk::family_name(f);
  std::printf("[ float ops ] families tested here:%s\n", ran.c_str());
#if defined(__x86_64__) || defined(__aarch64__)
  EXPECT_FALSE(tested_families().empty());
#endif
}

}  // namespace
