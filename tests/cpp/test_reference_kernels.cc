// Tests of the portable reference kernels (kernels/include/dvo/kernels/reference.h) against naive
// double-precision implementations written here from the definitions (docs/KERNELS.md).
//
// Tolerance: |got - ref| <= 1e-5 * max(1, |ref|), i.e. relative 1e-5, absolute 1e-5 near zero.
// Inputs are O(1), so float32 accumulation over the sizes used here stays well inside that
// (a dot product of length 100 in float has an error of a few 1e-7 of its magnitude).
// Row-range tests: pieces of a range give results bit-identical to one call on the whole range,
// and outputs outside the range (and padding columns) keep a sentinel bit pattern.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "dvo/kernels/reference.h"

namespace ref = dvo::kernels::ref;

namespace {

constexpr double kTol = 1e-5;
constexpr float kSentinel = -7777.25f;

std::vector<float> random_vec(std::size_t n, std::mt19937& rng, float lo = -1.0f, float hi = 1.0f) {
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (auto& x : v) x = u(rng);
  return v;
}

bool same_bits(float a, float b) { return std::memcmp(&a, &b, sizeof(float)) == 0; }

bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

// got[i] vs ref[i], i in [0, n): reports the first few failures.
::testing::AssertionResult all_close(const std::vector<float>& got, const std::vector<double>& ref,
                                     double tol = kTol) {
  if (got.size() != ref.size()) {
    return ::testing::AssertionFailure() << "size " << got.size() << " != " << ref.size();
  }
  int bad = 0;
  double worst = 0.0;
  std::string msg;
  for (std::size_t i = 0; i < got.size(); ++i) {
    const double err = std::fabs(static_cast<double>(got[i]) - ref[i]);
    const double lim = tol * std::max(1.0, std::fabs(ref[i]));
    const double rel = err / std::max(1.0, std::fabs(ref[i]));
    if (!(err <= lim)) {  // also catches NaN
      if (bad < 5) {
        msg += "\n  [" + std::to_string(i) + "] got " + std::to_string(got[i]) + " want " +
               std::to_string(ref[i]);
      }
      ++bad;
    }
    if (rel > worst || std::isnan(rel)) worst = rel;
  }
  if (bad) {
    return ::testing::AssertionFailure() << bad << " of " << got.size() << " values off (worst scaled error "
                                         << worst << ")" << msg;
  }
  return ::testing::AssertionSuccess();
}

// ---- naive references ----------------------------------------------------------------------------

// PyTorch's float source index for bilinear interpolation (UpSample.h: area_pixel_compute_scale,
// area_pixel_compute_source_index, guard_index_and_lambda), written out from its definition.
struct Tap {
  int i0, i1;
  double l0, l1;
};
Tap torch_linear_tap(int dst, int in, int out, bool align_corners) {
  if (in == out) return {dst, dst, 1.0, 0.0};
  float scale;
  if (align_corners) {
    scale = out > 1 ? float(in - 1) / float(out - 1) : 0.0f;
  } else {
    scale = float(in) / float(out);
  }
  float src = align_corners ? scale * float(dst) : scale * (float(dst) + 0.5f) - 0.5f;
  if (src < 0.0f) src = 0.0f;
  int i0 = std::min(static_cast<int>(std::floor(src)), in - 1);
  float l1 = std::min(std::max(src - float(i0), 0.0f), 1.0f);
  int i1 = i0 + (i0 < in - 1 ? 1 : 0);
  return {i0, i1, 1.0 - double(l1), double(l1)};
}

}  // namespace

// ==== GEMM =========================================================================================

namespace {

struct GemmCase {
  int m, n, k;
  bool bias, accumulate;
  float alpha;
};

void run_gemm_case(const GemmCase& cs, std::mt19937& rng, float w_range = 1.0f) {
  const int lda = cs.k + 3, ldw = cs.k + 1, ldc = cs.n + 2;
  auto a = random_vec(static_cast<std::size_t>(cs.m) * lda, rng);
  auto w = random_vec(static_cast<std::size_t>(cs.n) * ldw, rng, -w_range, w_range);
  auto bias = random_vec(cs.n, rng);
  std::vector<float> c(static_cast<std::size_t>(cs.m) * ldc);
  if (cs.accumulate) {
    c = random_vec(c.size(), rng);
  } else {
    // Must not be read: NaN would poison the result.
    std::fill(c.begin(), c.end(), std::numeric_limits<float>::quiet_NaN());
  }
  for (int i = 0; i < cs.m; ++i) c[static_cast<std::size_t>(i) * ldc + cs.n] = kSentinel;  // padding
  const std::vector<float> c0 = c;

  std::vector<double> want(static_cast<std::size_t>(cs.m) * cs.n);
  for (int i = 0; i < cs.m; ++i) {
    for (int j = 0; j < cs.n; ++j) {
      double s = 0.0;
      for (int p = 0; p < cs.k; ++p) s += double(a[i * lda + p]) * double(w[j * ldw + p]);
      if (cs.bias) s += bias[j];
      s *= cs.alpha;
      if (cs.accumulate) s += c0[i * ldc + j];
      want[i * cs.n + j] = s;
    }
  }

  ref::GemmArgs g;
  g.a = a.data();
  g.lda = lda;
  g.w = w.data();
  g.ldw = ldw;
  g.bias = cs.bias ? bias.data() : nullptr;
  g.c = c.data();
  g.ldc = ldc;
  g.n_cols = cs.n;
  g.k = cs.k;
  g.alpha = cs.alpha;
  g.accumulate = cs.accumulate;
  ref::gemm_f32(g, 0, cs.m);

  std::vector<float> got(want.size());
  for (int i = 0; i < cs.m; ++i) {
    for (int j = 0; j < cs.n; ++j) got[i * cs.n + j] = c[i * ldc + j];
    ASSERT_TRUE(same_bits(c[i * ldc + cs.n], kSentinel)) << "padding column written";
  }
  ASSERT_TRUE(all_close(got, want)) << "m=" << cs.m << " n=" << cs.n << " k=" << cs.k << " bias=" << cs.bias
                                    << " acc=" << cs.accumulate << " alpha=" << cs.alpha;
}

}  // namespace

TEST(Gemm, AllShapesAndVariants) {
  std::mt19937 rng(1234);
  const int sizes[] = {1, 3, 7, 17, 33, 64, 100};
  int cases = 0;
  for (int m : sizes) {
    for (int n : sizes) {
      for (int k : sizes) {
        run_gemm_case({m, n, k, true, false, 1.0f}, rng);
        run_gemm_case({m, n, k, false, false, 2.5f}, rng);
        run_gemm_case({m, n, k, false, true, 0.75f}, rng);
        run_gemm_case({m, n, k, true, true, -1.5f}, rng);
        if (HasFatalFailure()) return;
        cases += 4;
      }
    }
  }
  EXPECT_EQ(cases, 7 * 7 * 7 * 4);
}

TEST(Gemm, LongReductions) {
  // Model-sized k with weights scaled like PyTorch's Linear init (U(-1/sqrt(k), 1/sqrt(k))), so the
  // outputs and partial sums are O(1) as in a real layer. (With unscaled [-1, 1] weights the sums
  // reach ~sqrt(k) and the float rounding error of a k = 3072 reduction is itself ~1e-5 of O(1)
  // results: that would test float32, not the kernel.)
  std::mt19937 rng(99);
  for (int k : {768, 3072}) {
    run_gemm_case({5, 9, k, true, false, 1.0f}, rng, 1.0f / std::sqrt(float(k)));
    run_gemm_case({6, 3, k + 1, true, true, 0.5f}, rng, 1.0f / std::sqrt(float(k)));
  }
  // n_cols larger than one L2 tile of w rows (the kernel sweeps w in tiles of ~32K floats).
  run_gemm_case({7, 100, 768, true, true, 1.25f}, rng, 1.0f / std::sqrt(768.0f));
  run_gemm_case({3, 45, 3072, false, false, 1.0f}, rng, 1.0f / std::sqrt(3072.0f));
}

TEST(Gemm, KZeroGivesBias) {
  std::vector<float> bias = {1.5f, -2.0f, 0.25f};
  std::vector<float> c(2 * 3, std::numeric_limits<float>::quiet_NaN());
  float dummy = 0.0f;
  ref::GemmArgs g;
  g.a = &dummy;
  g.w = &dummy;
  g.bias = bias.data();
  g.c = c.data();
  g.ldc = 3;
  g.n_cols = 3;
  g.k = 0;
  g.alpha = 2.0f;
  ref::gemm_f32(g, 0, 2);
  for (int i = 0; i < 2; ++i) {
    for (int j = 0; j < 3; ++j) EXPECT_EQ(c[i * 3 + j], 2.0f * bias[j]);
  }
}

TEST(Gemm, RowRangesAreBitIdenticalAndIsolated) {
  std::mt19937 rng(7);
  const int m = 37, n = 19, k = 45, lda = 50, ldw = 47, ldc = 21;
  auto a = random_vec(m * lda, rng);
  auto w = random_vec(n * ldw, rng);
  auto bias = random_vec(n, rng);
  auto c_init = random_vec(m * ldc, rng);
  ref::GemmArgs g;
  g.a = a.data();
  g.lda = lda;
  g.w = w.data();
  g.ldw = ldw;
  g.bias = bias.data();
  g.ldc = ldc;
  g.n_cols = n;
  g.k = k;
  g.alpha = 0.8f;
  g.accumulate = true;

  std::vector<float> full = c_init;
  g.c = full.data();
  ref::gemm_f32(g, 0, m);

  std::vector<float> pieces = c_init;
  g.c = pieces.data();
  const int cuts[] = {0, 1, 6, 7, 20, 22, 37};
  for (int i = 0; i + 1 < 7; ++i) ref::gemm_f32(g, cuts[i], cuts[i + 1]);
  EXPECT_TRUE(same_bits(full, pieces));

  std::vector<float> part(m * ldc, kSentinel);
  std::copy(c_init.begin() + 5 * ldc, c_init.begin() + 23 * ldc, part.begin() + 5 * ldc);
  g.c = part.data();
  ref::gemm_f32(g, 5, 23);
  for (int i = 0; i < m; ++i) {
    for (int j = 0; j < ldc; ++j) {
      const float v = part[i * ldc + j];
      if (i >= 5 && i < 23 && j < n) {
        ASSERT_TRUE(same_bits(v, full[i * ldc + j])) << i << "," << j;
      } else if (i >= 5 && i < 23) {
        ASSERT_TRUE(same_bits(v, c_init[i * ldc + j])) << "padding " << i << "," << j;
      } else {
        ASSERT_TRUE(same_bits(v, kSentinel)) << "row outside range written: " << i;
      }
    }
  }
  ref::gemm_f32(g, 9, 9);  // empty range
  ref::gemm_f32(g, 9, 3);  // reversed range: nothing
  for (int j = 0; j < ldc; ++j) ASSERT_TRUE(same_bits(part[2 * ldc + j], kSentinel));
}

// ==== LayerNorm ====================================================================================

namespace {

std::vector<double> naive_layer_norm(const std::vector<float>& x, int ldx, const float* gamma,
                                     const float* beta, double eps, int dim, int rows) {
  std::vector<double> y(static_cast<std::size_t>(rows) * dim);
  for (int r = 0; r < rows; ++r) {
    double mean = 0.0;
    for (int i = 0; i < dim; ++i) mean += x[r * ldx + i];
    mean /= dim;
    double var = 0.0;
    for (int i = 0; i < dim; ++i) var += (x[r * ldx + i] - mean) * (x[r * ldx + i] - mean);
    var /= dim;  // biased
    for (int i = 0; i < dim; ++i) {
      y[r * dim + i] = (x[r * ldx + i] - mean) / std::sqrt(var + eps) * (gamma ? gamma[i] : 1.0) +
                       (beta ? beta[i] : 0.0);
    }
  }
  return y;
}

}  // namespace

TEST(LayerNorm, DimsOffsetsAndStrides) {
  std::mt19937 rng(11);
  for (int dim : {1, 7, 24, 768}) {
    for (float eps : {1e-6f, 1e-5f}) {
      for (float offset : {0.0f, 3.0f}) {
        const int rows = 6, ldx = dim + 5, ldy = dim + 2;
        auto x = random_vec(rows * ldx, rng, offset - 1.0f, offset + 1.0f);
        auto gamma = random_vec(dim, rng, 0.5f, 1.5f);
        auto beta = random_vec(dim, rng);
        std::vector<float> y(rows * ldy, kSentinel);
        ref::layer_norm_f32(x.data(), ldx, gamma.data(), beta.data(), eps, y.data(), ldy, dim, 0, rows);
        auto want = naive_layer_norm(x, ldx, gamma.data(), beta.data(), eps, dim, rows);
        std::vector<float> got(rows * dim);
        for (int r = 0; r < rows; ++r) {
          for (int i = 0; i < dim; ++i) got[r * dim + i] = y[r * ldy + i];
          for (int i = dim; i < ldy; ++i) ASSERT_TRUE(same_bits(y[r * ldy + i], kSentinel));
        }
        ASSERT_TRUE(all_close(got, want)) << "dim " << dim << " eps " << eps << " offset " << offset;
      }
    }
  }
}

TEST(LayerNorm, LargeOffsetSmallSpread) {
  // Mean 1000, spread 0.01: a one-pass E[x^2] - E[x]^2 in float would lose everything.
  std::mt19937 rng(12);
  for (int dim : {24, 768}) {
    const int rows = 3;
    auto x = random_vec(rows * dim, rng, 999.99f, 1000.01f);
    auto gamma = random_vec(dim, rng);
    auto beta = random_vec(dim, rng);
    std::vector<float> y(rows * dim);
    ref::layer_norm_f32(x.data(), dim, gamma.data(), beta.data(), 1e-6f, y.data(), dim, dim, 0, rows);
    EXPECT_TRUE(all_close(y, naive_layer_norm(x, dim, gamma.data(), beta.data(), 1e-6, dim, rows)));
  }
}

TEST(LayerNorm, DimOneGivesBeta) {
  std::vector<float> x = {3.0f, -2.0f}, y(2), gamma = {2.0f}, beta = {0.5f};
  ref::layer_norm_f32(x.data(), 1, gamma.data(), beta.data(), 1e-6f, y.data(), 1, 1, 0, 2);
  EXPECT_EQ(y[0], 0.5f);
  EXPECT_EQ(y[1], 0.5f);
}

TEST(LayerNorm, InPlaceNullAffineAndRanges) {
  std::mt19937 rng(13);
  const int rows = 9, dim = 24, ld = 30;
  auto x = random_vec(rows * ld, rng);
  // In place, no gamma/beta.
  std::vector<float> y = x;
  ref::layer_norm_f32(y.data(), ld, nullptr, nullptr, 1e-6f, y.data(), ld, dim, 0, rows);
  auto want = naive_layer_norm(x, ld, nullptr, nullptr, 1e-6, dim, rows);
  std::vector<float> got(rows * dim);
  for (int r = 0; r < rows; ++r) {
    for (int i = 0; i < dim; ++i) got[r * dim + i] = y[r * ld + i];
  }
  EXPECT_TRUE(all_close(got, want));
  // Pieces vs full, and rows outside the range untouched.
  auto gamma = random_vec(dim, rng), beta = random_vec(dim, rng);
  std::vector<float> full(rows * ld, kSentinel), pieces(rows * ld, kSentinel), part(rows * ld, kSentinel);
  ref::layer_norm_f32(x.data(), ld, gamma.data(), beta.data(), 1e-6f, full.data(), ld, dim, 0, rows);
  ref::layer_norm_f32(x.data(), ld, gamma.data(), beta.data(), 1e-6f, pieces.data(), ld, dim, 0, 4);
  ref::layer_norm_f32(x.data(), ld, gamma.data(), beta.data(), 1e-6f, pieces.data(), ld, dim, 4, 5);
  ref::layer_norm_f32(x.data(), ld, gamma.data(), beta.data(), 1e-6f, pieces.data(), ld, dim, 5, rows);
  EXPECT_TRUE(same_bits(full, pieces));
  ref::layer_norm_f32(x.data(), ld, gamma.data(), beta.data(), 1e-6f, part.data(), ld, dim, 2, 6);
  for (int r = 0; r < rows; ++r) {
    for (int i = 0; i < ld; ++i) {
      const bool inside = r >= 2 && r < 6 && i < dim;
      ASSERT_TRUE(same_bits(part[r * ld + i], inside ? full[r * ld + i] : kSentinel)) << r << "," << i;
    }
  }
}

// ==== element-wise =================================================================================

TEST(Elementwise, GeluExact) {
  std::mt19937 rng(21);
  for (std::size_t n : {std::size_t(0), std::size_t(1), std::size_t(5), std::size_t(1000)}) {
    auto x = random_vec(n, rng, -8.0f, 8.0f);
    if (n >= 5) {
      x[0] = 0.0f;
      x[1] = 30.0f;
      x[2] = -30.0f;
      x[3] = 1e-4f;
      x[4] = -0.5f;
    }
    std::vector<double> want(n);
    for (std::size_t i = 0; i < n; ++i) want[i] = 0.5 * x[i] * (1.0 + std::erf(x[i] / std::sqrt(2.0)));
    ref::gelu_f32(x.data(), n);
    EXPECT_TRUE(all_close(x, want)) << n;
  }
  // Exact GELU differs from the tanh approximation by ~1e-4 near x = 2: make sure it is not that.
  float v = 2.0f;
  ref::gelu_f32(&v, 1);
  const double tanh_approx = 0.5 * 2.0 * (1.0 + std::tanh(std::sqrt(2.0 / 3.14159265358979323846) * (2.0 + 0.044715 * 8.0)));
  EXPECT_NEAR(v, 0.5 * 2.0 * (1.0 + std::erf(2.0 / std::sqrt(2.0))), 1e-6);
  EXPECT_GT(std::fabs(v - tanh_approx), 1e-5);
}

TEST(Elementwise, ReluAddExact) {
  std::mt19937 rng(22);
  const std::size_t n = 1001;
  auto x = random_vec(n, rng, -2.0f, 2.0f);
  x[3] = std::numeric_limits<float>::quiet_NaN();
  auto y = random_vec(n, rng, -2.0f, 2.0f);
  std::vector<float> r = x;
  ref::relu_f32(r.data(), n);
  std::vector<float> rc(n + 1, kSentinel);
  ref::relu_copy_f32(x.data(), rc.data(), n);
  EXPECT_TRUE(same_bits(rc[n], kSentinel));
  for (std::size_t i = 0; i < n; ++i) {
    if (i == 3) {
      EXPECT_TRUE(std::isnan(r[i]));  // torch.relu propagates NaN
      EXPECT_TRUE(std::isnan(rc[i]));
      continue;
    }
    const float want = x[i] > 0.0f ? x[i] : 0.0f;
    ASSERT_EQ(r[i], want) << i;
    ASSERT_EQ(rc[i], want) << i;
  }
  std::vector<float> s = y;
  ref::add_f32(x.data(), s.data(), n);
  for (std::size_t i = 0; i < n; ++i) {
    if (i == 3) continue;
    // A float sum is correctly rounded: the double sum rounded to float is the exact answer.
    ASSERT_EQ(s[i], static_cast<float>(double(x[i]) + double(y[i]))) << i;
  }
}

TEST(Elementwise, SigmoidDisparityToDepth) {
  std::mt19937 rng(23);
  const float min_d = 0.1f, max_d = 100.0f;
  auto x = random_vec(500, rng, -15.0f, 15.0f);
  x[0] = 0.0f;
  x[1] = 200.0f;
  x[2] = -200.0f;
  x[3] = 1e30f;
  x[4] = -1e30f;
  std::vector<float> d(x.size() + 1, kSentinel);
  ref::sigmoid_disparity_to_depth(x.data(), d.data(), x.size(), min_d, max_d);
  EXPECT_TRUE(same_bits(d[x.size()], kSentinel));
  std::vector<double> want(x.size());
  const double lo = 1.0 / double(max_d), hi = 1.0 / double(min_d);
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double sig = 1.0 / (1.0 + std::exp(-double(x[i])));
    want[i] = 1.0 / (lo + (hi - lo) * sig);
  }
  d.pop_back();
  // Depths reach 100: compare relative to the value.
  EXPECT_TRUE(all_close(d, want));
  for (std::size_t i = 0; i < x.size(); ++i) {
    ASSERT_GE(d[i], min_d * (1 - 1e-6)) << i;
    ASSERT_LE(d[i], max_d * (1 + 1e-6)) << i;
  }
  EXPECT_NEAR(d[1], min_d, 1e-6);
  EXPECT_NEAR(d[2], max_d, 1e-4);
}

// ==== attention ====================================================================================

namespace {

struct AttnBuffers {
  int n_q, n_keys, heads, hd, ldq, ldk, ldv, ldo;
  std::vector<float> q, k, v;
};

AttnBuffers make_attn(int n_q, int n_keys, int heads, int hd, std::mt19937& rng) {
  AttnBuffers b;
  b.n_q = n_q;
  b.n_keys = n_keys;
  b.heads = heads;
  b.hd = hd;
  b.ldq = heads * hd + 3;
  b.ldk = heads * hd + 1;
  b.ldv = heads * hd + 5;
  b.ldo = heads * hd + 2;
  b.q = random_vec(n_q * b.ldq, rng);
  b.k = random_vec(n_keys * b.ldk, rng);
  b.v = random_vec(n_keys * b.ldv, rng);
  return b;
}

// Full score matrix, softmax, weighted sum, in double. Returns [n_q][hd].
std::vector<double> naive_attention(const AttnBuffers& b, int h, double scale) {
  std::vector<double> s(static_cast<std::size_t>(b.n_q) * b.n_keys);
  for (int i = 0; i < b.n_q; ++i) {
    for (int t = 0; t < b.n_keys; ++t) {
      double d = 0.0;
      for (int j = 0; j < b.hd; ++j) d += double(b.q[i * b.ldq + h * b.hd + j]) * b.k[t * b.ldk + h * b.hd + j];
      s[i * b.n_keys + t] = d * scale;
    }
  }
  for (int i = 0; i < b.n_q; ++i) {
    double mx = -INFINITY, sum = 0.0;
    for (int t = 0; t < b.n_keys; ++t) mx = std::max(mx, s[i * b.n_keys + t]);
    for (int t = 0; t < b.n_keys; ++t) sum += std::exp(s[i * b.n_keys + t] - mx);
    for (int t = 0; t < b.n_keys; ++t) s[i * b.n_keys + t] = std::exp(s[i * b.n_keys + t] - mx) / sum;
  }
  std::vector<double> out(static_cast<std::size_t>(b.n_q) * b.hd, 0.0);
  for (int i = 0; i < b.n_q; ++i) {
    for (int j = 0; j < b.hd; ++j) {
      for (int t = 0; t < b.n_keys; ++t) out[i * b.hd + j] += s[i * b.n_keys + t] * b.v[t * b.ldv + h * b.hd + j];
    }
  }
  return out;
}

ref::AttentionArgs attn_args(const AttnBuffers& b, float* out, float scale) {
  ref::AttentionArgs a;
  a.q = b.q.data();
  a.ldq = b.ldq;
  a.k = b.k.data();
  a.ldk = b.ldk;
  a.v = b.v.data();
  a.ldv = b.ldv;
  a.out = out;
  a.ldo = b.ldo;
  a.n_keys = b.n_keys;
  a.head_dim = b.hd;
  a.scale = scale;
  return a;
}

}  // namespace

TEST(Attention, MatchesNaiveAndWritesOnlyItsHead) {
  std::mt19937 rng(31);
  for (int hd : {8, 12, 64}) {
    for (int n_keys : {1, 5, 35}) {
      for (int n_q : {1, 7}) {
        const int heads = 3;
        AttnBuffers b = make_attn(n_q, n_keys, heads, hd, rng);
        const float scale = 1.0f / std::sqrt(float(hd));
        for (int h = 0; h < heads; ++h) {
          std::vector<float> out(n_q * b.ldo, kSentinel);
          // Scratch with guards: the kernel may use exactly n_keys floats.
          std::vector<float> scratch(n_keys + 2, kSentinel);
          ref::attention_f32(attn_args(b, out.data(), scale), h, 0, n_q, scratch.data() + 1);
          ASSERT_TRUE(same_bits(scratch[0], kSentinel));
          ASSERT_TRUE(same_bits(scratch[n_keys + 1], kSentinel));
          auto want = naive_attention(b, h, scale);
          std::vector<float> got(n_q * hd);
          for (int i = 0; i < n_q; ++i) {
            for (int c = 0; c < b.ldo; ++c) {
              const bool mine = c >= h * hd && c < (h + 1) * hd;
              if (mine) {
                got[i * hd + c - h * hd] = out[i * b.ldo + c];
              } else {
                ASSERT_TRUE(same_bits(out[i * b.ldo + c], kSentinel)) << "column " << c << " of head " << h;
              }
            }
          }
          ASSERT_TRUE(all_close(got, want)) << "hd " << hd << " n_keys " << n_keys << " n_q " << n_q << " head " << h;
        }
      }
    }
  }
}

TEST(Attention, LargeScoresNeedMaxSubtraction) {
  // Small integers: every score is an exact integer in [64, 128], so exp(score) overflows float but
  // exp(score - max) does not; the float kernel sees the same exact scores as the double reference.
  std::mt19937 rng(32);
  std::uniform_int_distribution<int> ui(2, 4);
  const int n_q = 3, n_keys = 9, hd = 8;
  AttnBuffers b = make_attn(n_q, n_keys, 1, hd, rng);
  for (auto& x : b.q) x = 4.0f;
  for (auto& x : b.k) x = float(ui(rng));
  for (int variant = 0; variant < 2; ++variant) {
    if (variant == 1) {
      // The last key dominates by > 88 (exp overflows unless the true row maximum is subtracted).
      for (int j = 0; j < hd; ++j) b.k[(n_keys - 1) * b.ldk + j] = 16.0f;
    }
    std::vector<float> out(n_q * b.ldo), scratch(n_keys);
    ref::attention_f32(attn_args(b, out.data(), 1.0f), 0, 0, n_q, scratch.data());
    auto want = naive_attention(b, 0, 1.0);
    std::vector<float> got(n_q * hd);
    for (int i = 0; i < n_q; ++i) {
      for (int j = 0; j < hd; ++j) got[i * hd + j] = out[i * b.ldo + j];
    }
    EXPECT_TRUE(all_close(got, want)) << "variant " << variant;
  }
}

TEST(Attention, RowRangesAndInPlace) {
  std::mt19937 rng(33);
  const int n_q = 13, n_keys = 35, heads = 2, hd = 12;
  AttnBuffers b = make_attn(n_q, n_keys, heads, hd, rng);
  const float scale = 0.3f;
  std::vector<float> scratch(n_keys);
  std::vector<float> full(n_q * b.ldo, kSentinel), pieces(n_q * b.ldo, kSentinel), part(n_q * b.ldo, kSentinel);
  ref::attention_f32(attn_args(b, full.data(), scale), 1, 0, n_q, scratch.data());
  for (auto r : {std::pair<int, int>{0, 2}, {2, 3}, {3, 10}, {10, 13}}) {
    ref::attention_f32(attn_args(b, pieces.data(), scale), 1, r.first, r.second, scratch.data());
  }
  EXPECT_TRUE(same_bits(full, pieces));
  ref::attention_f32(attn_args(b, part.data(), scale), 1, 4, 9, scratch.data());
  for (int i = 0; i < n_q; ++i) {
    for (int c = 0; c < b.ldo; ++c) {
      const bool inside = i >= 4 && i < 9 && c >= hd && c < 2 * hd;
      ASSERT_TRUE(same_bits(part[i * b.ldo + c], inside ? full[i * b.ldo + c] : kSentinel)) << i << "," << c;
    }
  }
  // out aliasing q (same ld), head by head: the result equals the out-of-place one.
  std::vector<float> oop(n_q * b.ldq, kSentinel);
  for (int h = 0; h < heads; ++h) {
    ref::AttentionArgs a = attn_args(b, oop.data(), scale);
    a.ldo = b.ldq;
    ref::attention_f32(a, h, 0, n_q, scratch.data());
  }
  AttnBuffers inplace = b;
  for (int h = 0; h < heads; ++h) {
    ref::AttentionArgs a = attn_args(inplace, inplace.q.data(), scale);
    a.ldo = inplace.ldq;
    ref::attention_f32(a, h, 0, n_q, scratch.data());
  }
  for (int i = 0; i < n_q; ++i) {
    for (int c = 0; c < heads * hd; ++c) ASSERT_TRUE(same_bits(inplace.q[i * b.ldq + c], oop[i * b.ldq + c]));
  }
}

// ==== RoPE 2-D =====================================================================================

TEST(Rope2d, TablesMatchClosedForm) {
  for (int hd : {4, 16, 64}) {
    for (float f0 : {1.0f, 0.5f}) {
      const int max_pos = 64, q = hd / 4;
      std::vector<float> c(max_pos * q + 1, kSentinel), s(max_pos * q + 1, kSentinel);
      ref::rope2d_tables(hd, max_pos, 100.0f, f0, c.data(), s.data());
      EXPECT_TRUE(same_bits(c[max_pos * q], kSentinel));
      EXPECT_TRUE(same_bits(s[max_pos * q], kSentinel));
      std::vector<double> wc(max_pos * q), ws(max_pos * q);
      for (int p = 0; p < max_pos; ++p) {
        for (int i = 0; i < q; ++i) {
          const double ang = p * double(f0) / std::pow(100.0, 2.0 * i / (hd / 2));
          wc[p * q + i] = std::cos(ang);
          ws[p * q + i] = std::sin(ang);
        }
      }
      c.pop_back();
      s.pop_back();
      EXPECT_TRUE(all_close(c, wc)) << hd << " " << f0;
      EXPECT_TRUE(all_close(s, ws)) << hd << " " << f0;
    }
  }
}

TEST(Rope2d, RotatesEachPairByItsAngle) {
  std::mt19937 rng(41);
  std::uniform_int_distribution<int> upos(0, 12);
  for (int hd : {4, 8, 16, 64}) {
    for (int heads : {1, 3}) {
      for (float f0 : {1.0f, 0.5f}) {
        const int rows = 9, ld = heads * hd + 2, max_pos = 13, q = hd / 4, half = hd / 2;
        const float base = 100.0f;
        std::vector<float> ct(max_pos * q), st(max_pos * q);
        ref::rope2d_tables(hd, max_pos, base, f0, ct.data(), st.data());
        auto x = random_vec(rows * ld, rng);
        for (int r = 0; r < rows; ++r) {
          for (int c = heads * hd; c < ld; ++c) x[r * ld + c] = kSentinel;
        }
        std::vector<int32_t> py(rows), px(rows);
        for (int r = 0; r < rows; ++r) {
          py[r] = upos(rng);
          px[r] = upos(rng);
        }
        std::vector<double> want(rows * ld);
        for (int r = 0; r < rows; ++r) {
          for (int c = 0; c < ld; ++c) want[r * ld + c] = x[r * ld + c];
          for (int h = 0; h < heads; ++h) {
            for (int part = 0; part < 2; ++part) {
              const int pos = part == 0 ? py[r] : px[r];
              const int o = r * ld + h * hd + part * half;
              for (int i = 0; i < q; ++i) {
                const double ang = pos * double(f0) / std::pow(double(base), 2.0 * i / half);
                const double a = x[o + i], b = x[o + i + q];
                want[o + i] = a * std::cos(ang) - b * std::sin(ang);
                want[o + i + q] = b * std::cos(ang) + a * std::sin(ang);
              }
            }
          }
        }
        ref::Rope2dArgs g;
        g.x = x.data();
        g.ld = ld;
        g.heads = heads;
        g.head_dim = hd;
        g.pos_y = py.data();
        g.pos_x = px.data();
        g.cos_table = ct.data();
        g.sin_table = st.data();
        std::vector<float> orig = x;
        ref::rope2d_f32(g, 0, 4);
        ref::rope2d_f32(g, 4, rows);
        ASSERT_TRUE(all_close(x, want)) << "hd " << hd << " heads " << heads << " f0 " << f0;
        // Rows outside a range untouched.
        std::vector<float> y = orig;
        g.x = y.data();
        ref::rope2d_f32(g, 3, 5);
        for (int r = 0; r < rows; ++r) {
          for (int c = 0; c < ld; ++c) {
            const bool inside = r >= 3 && r < 5;
            ASSERT_TRUE(same_bits(y[r * ld + c], inside ? x[r * ld + c] : orig[r * ld + c]));
          }
        }
      }
    }
  }
}

// ==== cosine positional embedding ==================================================================

namespace {

// MAE's get_1d_sincos_pos_embed_from_grid for one position: [sin(p w), cos(p w)], D/2 each.
std::vector<double> mae_1d(int D, double p) {
  std::vector<double> e(D);
  for (int k = 0; k < D / 2; ++k) {
    const double omega = 1.0 / std::pow(10000.0, k / (D / 2.0));
    e[k] = std::sin(p * omega);
    e[D / 2 + k] = std::cos(p * omega);
  }
  return e;
}

}  // namespace

TEST(CosinePosEmbed, ClosedForm) {
  const std::pair<int, int> grids[] = {{1, 1}, {3, 5}, {5, 3}, {16, 20}};
  for (int dim : {4, 8, 24, 768}) {
    for (auto gr : grids) {
      const int gh = gr.first, gw = gr.second, n = gh * gw;
      std::vector<float> out(n * dim + 1, kSentinel);
      ref::cosine_pos_embed_2d(dim, gh, gw, out.data());
      EXPECT_TRUE(same_bits(out[n * dim], kSentinel));
      out.pop_back();
      std::vector<double> want(n * dim);
      for (int t = 0; t < n; ++t) {
        // np.meshgrid(grid_w, grid_h): the first half of the channels encodes the column.
        auto ecol = mae_1d(dim / 2, t % gw);
        auto erow = mae_1d(dim / 2, t / gw);
        for (int c = 0; c < dim / 2; ++c) {
          want[t * dim + c] = ecol[c];
          want[t * dim + dim / 2 + c] = erow[c];
        }
      }
      ASSERT_TRUE(all_close(out, want)) << dim << " " << gh << "x" << gw;
    }
  }
  // dim 4: [sin(col), cos(col), sin(row), cos(row)] literally.
  std::vector<float> e(6 * 4);
  ref::cosine_pos_embed_2d(4, 2, 3, e.data());
  const int t = 5;  // row 1, column 2
  EXPECT_NEAR(e[t * 4 + 0], std::sin(2.0), 1e-7);
  EXPECT_NEAR(e[t * 4 + 1], std::cos(2.0), 1e-7);
  EXPECT_NEAR(e[t * 4 + 2], std::sin(1.0), 1e-7);
  EXPECT_NEAR(e[t * 4 + 3], std::cos(1.0), 1e-7);
}

// ==== conv2d =======================================================================================

namespace {

struct ConvCase {
  int h, w, cin, cout, k, s, pad;
  bool bias, residual;
};

struct ConvData {
  ConvCase cs;
  int oh, ow;
  std::vector<float> in, w, bias, residual;
};

ConvData make_conv(const ConvCase& cs, std::mt19937& rng) {
  ConvData d;
  d.cs = cs;
  d.oh = (cs.h + 2 * cs.pad - cs.k) / cs.s + 1;
  d.ow = (cs.w + 2 * cs.pad - cs.k) / cs.s + 1;
  d.in = random_vec(cs.h * cs.w * cs.cin, rng);
  d.w = random_vec(cs.cout * cs.k * cs.k * cs.cin, rng);
  d.bias = random_vec(cs.cout, rng);
  d.residual = random_vec(d.oh * d.ow * cs.cout, rng);
  return d;
}

ref::Conv2dArgs conv_args(const ConvData& d, float* out) {
  ref::Conv2dArgs a;
  a.in = d.in.data();
  a.in_h = d.cs.h;
  a.in_w = d.cs.w;
  a.in_c = d.cs.cin;
  a.w = d.w.data();
  a.bias = d.cs.bias ? d.bias.data() : nullptr;
  a.out_c = d.cs.cout;
  a.kernel = d.cs.k;
  a.stride = d.cs.s;
  a.pad = d.cs.pad;
  a.out = out;
  a.residual = d.cs.residual ? d.residual.data() : nullptr;
  return a;
}

// Every output, every tap, explicit bounds checks.
std::vector<double> naive_conv(const ConvData& d) {
  const ConvCase& c = d.cs;
  std::vector<double> out(d.oh * d.ow * c.cout);
  for (int oy = 0; oy < d.oh; ++oy) {
    for (int ox = 0; ox < d.ow; ++ox) {
      for (int co = 0; co < c.cout; ++co) {
        double s = c.bias ? d.bias[co] : 0.0;
        for (int ky = 0; ky < c.k; ++ky) {
          for (int kx = 0; kx < c.k; ++kx) {
            const int iy = oy * c.s + ky - c.pad, ix = ox * c.s + kx - c.pad;
            if (iy < 0 || iy >= c.h || ix < 0 || ix >= c.w) continue;
            for (int ci = 0; ci < c.cin; ++ci) {
              s += double(d.in[(iy * c.w + ix) * c.cin + ci]) * d.w[((co * c.k + ky) * c.k + kx) * c.cin + ci];
            }
          }
        }
        const int o = (oy * d.ow + ox) * c.cout + co;
        if (c.residual) s += d.residual[o];
        out[o] = s;
      }
    }
  }
  return out;
}

}  // namespace

TEST(Conv2d, OutSize) {
  EXPECT_EQ(ref::conv2d_out_size(7, 3, 2, 1), 4);
  EXPECT_EQ(ref::conv2d_out_size(5, 1, 1, 0), 5);
  EXPECT_EQ(ref::conv2d_out_size(8, 3, 2, 1), 4);
  EXPECT_EQ(ref::conv2d_out_size(16, 3, 1, 1), 16);
  EXPECT_EQ(ref::conv2d_out_size(2, 3, 1, 0), 0);
  EXPECT_EQ(ref::conv2d_out_size(1, 3, 2, 1), 1);
}

TEST(Conv2d, MatchesNaive) {
  std::mt19937 rng(51);
  const std::pair<int, int> sizes[] = {{1, 1}, {7, 5}, {6, 9}, {13, 11}, {2, 17}};
  int cases = 0;
  for (auto hw : sizes) {
    for (int k : {1, 3}) {
      for (int s : {1, 2}) {
        for (int pad : {0, 1}) {
          if (hw.first + 2 * pad < k || hw.second + 2 * pad < k) continue;
          for (int cin : {1, 3, 17}) {
            for (int cout : {1, 3, 6}) {
              const bool bias = (cin + cout) % 2 == 0;
              const bool residual = (cin * cout + k) % 3 == 0;
              ConvData d = make_conv({hw.first, hw.second, cin, cout, k, s, pad, bias, residual}, rng);
              ASSERT_EQ(ref::conv2d_out_size(hw.first, k, s, pad), d.oh);
              std::vector<float> out(d.oh * d.ow * cout + 1, kSentinel);
              ref::conv2d_nhwc_f32(conv_args(d, out.data()), 0, d.oh);
              ASSERT_TRUE(same_bits(out.back(), kSentinel));
              out.pop_back();
              ASSERT_TRUE(all_close(out, naive_conv(d)))
                  << hw.first << "x" << hw.second << " cin " << cin << " cout " << cout << " k " << k
                  << " s " << s << " pad " << pad << " bias " << bias << " res " << residual;
              ++cases;
            }
          }
        }
      }
    }
  }
  EXPECT_GT(cases, 300);
}

TEST(Conv2d, WideKernelsAndPaddingBeyondInput) {
  std::mt19937 rng(52);
  const ConvCase cases[] = {
      {9, 8, 5, 7, 5, 1, 2, true, false},  {9, 8, 5, 7, 5, 2, 2, true, true},
      {6, 6, 4, 3, 1, 1, 1, true, false},  // k=1, pad=1: border outputs have no tap (bias only)
      {4, 3, 2, 5, 3, 1, 3, true, true},   // pad 3 > kernel 3
      {5, 40, 9, 4, 3, 1, 1, false, true}, // long rows: many interior blocks of four pixels
      {3, 3, 256, 2, 3, 1, 1, true, false},
  };
  for (const auto& cs : cases) {
    ConvData d = make_conv(cs, rng);
    std::vector<float> out(d.oh * d.ow * cs.cout);
    ref::conv2d_nhwc_f32(conv_args(d, out.data()), 0, d.oh);
    ASSERT_TRUE(all_close(out, naive_conv(d))) << cs.h << "x" << cs.w << " k " << cs.k << " pad " << cs.pad;
  }
}

TEST(Conv2d, RowRangesAndResidualInPlace) {
  std::mt19937 rng(53);
  for (int s : {1, 2}) {
    ConvData d = make_conv({13, 11, 5, 6, 3, s, 1, true, true}, rng);
    const int n = d.oh * d.ow * d.cs.cout, row = d.ow * d.cs.cout;
    std::vector<float> full(n, kSentinel), pieces(n, kSentinel), part(n, kSentinel);
    ref::conv2d_nhwc_f32(conv_args(d, full.data()), 0, d.oh);
    ref::conv2d_nhwc_f32(conv_args(d, pieces.data()), 0, 2);
    ref::conv2d_nhwc_f32(conv_args(d, pieces.data()), 2, 3);
    ref::conv2d_nhwc_f32(conv_args(d, pieces.data()), 3, d.oh);
    EXPECT_TRUE(same_bits(full, pieces));
    ref::conv2d_nhwc_f32(conv_args(d, part.data()), 1, 3);
    for (int i = 0; i < n; ++i) {
      const bool inside = i >= row && i < 3 * row;
      ASSERT_TRUE(same_bits(part[i], inside ? full[i] : kSentinel)) << i;
    }
    // residual == out: out holds the residual and receives conv + residual.
    std::vector<float> io = d.residual;
    ref::Conv2dArgs a = conv_args(d, io.data());
    a.residual = io.data();
    ref::conv2d_nhwc_f32(a, 0, d.oh);
    EXPECT_TRUE(same_bits(io, full));
  }
}

// ==== conv transpose ===============================================================================

namespace {

struct DeconvCase {
  int h, w, cin, cout, k, s;
  bool bias;
};

}  // namespace

TEST(ConvTranspose2d, OutSize) {
  EXPECT_EQ(ref::conv_transpose2d_out_size(5, 2, 2), 10);
  EXPECT_EQ(ref::conv_transpose2d_out_size(5, 4, 4), 20);
  EXPECT_EQ(ref::conv_transpose2d_out_size(3, 3, 2), 7);
  EXPECT_EQ(ref::conv_transpose2d_out_size(1, 4, 4), 4);
}

TEST(ConvTranspose2d, MatchesScatterAdd) {
  std::mt19937 rng(61);
  std::vector<DeconvCase> cases;
  for (auto ks : {std::pair<int, int>{2, 2}, {4, 4}, {3, 2}, {1, 1}, {3, 1}}) {
    for (auto hw : {std::pair<int, int>{1, 1}, {3, 2}, {5, 7}}) {
      for (int cin : {1, 5, 16}) {
        for (int cout : {1, 3, 4, 7}) {
          cases.push_back({hw.first, hw.second, cin, cout, ks.first, ks.second, (cin + cout) % 2 == 1});
        }
      }
    }
  }
  for (const auto& cs : cases) {
    const int oh = (cs.h - 1) * cs.s + cs.k, ow = (cs.w - 1) * cs.s + cs.k;
    auto in = random_vec(cs.h * cs.w * cs.cin, rng);
    auto w = random_vec(cs.k * cs.k * cs.cout * cs.cin, rng);
    auto bias = random_vec(cs.cout, rng);
    // Scatter-add: every input pixel adds its contribution to every output it reaches.
    std::vector<double> want(oh * ow * cs.cout, 0.0);
    for (int o = 0; o < oh * ow; ++o) {
      for (int co = 0; co < cs.cout; ++co) want[o * cs.cout + co] = cs.bias ? bias[co] : 0.0;
    }
    for (int iy = 0; iy < cs.h; ++iy) {
      for (int ix = 0; ix < cs.w; ++ix) {
        for (int ky = 0; ky < cs.k; ++ky) {
          for (int kx = 0; kx < cs.k; ++kx) {
            for (int co = 0; co < cs.cout; ++co) {
              double s = 0.0;
              for (int ci = 0; ci < cs.cin; ++ci) {
                s += double(in[(iy * cs.w + ix) * cs.cin + ci]) * w[((ky * cs.k + kx) * cs.cout + co) * cs.cin + ci];
              }
              want[((iy * cs.s + ky) * ow + ix * cs.s + kx) * cs.cout + co] += s;
            }
          }
        }
      }
    }
    std::vector<float> out(oh * ow * cs.cout + 1, kSentinel);
    ref::ConvTranspose2dArgs a;
    a.in = in.data();
    a.in_h = cs.h;
    a.in_w = cs.w;
    a.in_c = cs.cin;
    a.w = w.data();
    a.bias = cs.bias ? bias.data() : nullptr;
    a.out_c = cs.cout;
    a.kernel = cs.k;
    a.stride = cs.s;
    a.out = out.data();
    ASSERT_EQ(ref::conv_transpose2d_out_size(cs.h, cs.k, cs.s), oh);
    ref::conv_transpose2d_nhwc_f32(a, 0, oh);
    ASSERT_TRUE(same_bits(out.back(), kSentinel));
    out.pop_back();
    ASSERT_TRUE(all_close(out, want)) << cs.h << "x" << cs.w << " cin " << cs.cin << " cout " << cs.cout
                                      << " k " << cs.k << " s " << cs.s;
  }
}

TEST(ConvTranspose2d, RowRanges) {
  std::mt19937 rng(62);
  for (auto ks : {std::pair<int, int>{2, 2}, {4, 4}, {3, 2}}) {
    const int h = 5, w = 4, cin = 6, cout = 5, k = ks.first, s = ks.second;
    const int oh = (h - 1) * s + k, ow = (w - 1) * s + k, row = ow * cout;
    auto in = random_vec(h * w * cin, rng);
    auto wt = random_vec(k * k * cout * cin, rng);
    auto bias = random_vec(cout, rng);
    ref::ConvTranspose2dArgs a;
    a.in = in.data();
    a.in_h = h;
    a.in_w = w;
    a.in_c = cin;
    a.w = wt.data();
    a.bias = bias.data();
    a.out_c = cout;
    a.kernel = k;
    a.stride = s;
    std::vector<float> full(oh * row, kSentinel), pieces(oh * row, kSentinel), part(oh * row, kSentinel);
    a.out = full.data();
    ref::conv_transpose2d_nhwc_f32(a, 0, oh);
    a.out = pieces.data();
    for (int y = 0; y < oh; y += 3) ref::conv_transpose2d_nhwc_f32(a, y, std::min(oh, y + 3));
    EXPECT_TRUE(same_bits(full, pieces));
    a.out = part.data();
    ref::conv_transpose2d_nhwc_f32(a, 3, 6);  // odd start: rows gathered from two input rows
    for (int i = 0; i < oh * row; ++i) {
      const bool inside = i >= 3 * row && i < 6 * row;
      ASSERT_TRUE(same_bits(part[i], inside ? full[i] : kSentinel)) << i;
    }
  }
}

// ==== bilinear resize ==============================================================================

namespace {

std::vector<double> naive_resize(const std::vector<float>& in, int ih, int iw, int ch, int oh, int ow,
                                 bool align) {
  std::vector<double> out(oh * ow * ch);
  for (int y = 0; y < oh; ++y) {
    const Tap ty = torch_linear_tap(y, ih, oh, align);
    for (int x = 0; x < ow; ++x) {
      const Tap tx = torch_linear_tap(x, iw, ow, align);
      for (int c = 0; c < ch; ++c) {
        auto at = [&](int yy, int xx) { return double(in[(yy * iw + xx) * ch + c]); };
        out[(y * ow + x) * ch + c] = ty.l0 * (tx.l0 * at(ty.i0, tx.i0) + tx.l1 * at(ty.i0, tx.i1)) +
                                     ty.l1 * (tx.l0 * at(ty.i1, tx.i0) + tx.l1 * at(ty.i1, tx.i1));
      }
    }
  }
  return out;
}

}  // namespace

TEST(Resize, LiteralValues) {
  // A 1 x 2 map [0, 1] resized to 1 x 4.
  const float in[2] = {0.0f, 1.0f};
  float out[4];
  ref::resize_bilinear_nhwc_f32(in, 1, 2, 1, out, 1, 4, true, 0, 1);
  EXPECT_NEAR(out[0], 0.0, 1e-7);
  EXPECT_NEAR(out[1], 1.0 / 3.0, 1e-7);
  EXPECT_NEAR(out[2], 2.0 / 3.0, 1e-7);
  EXPECT_NEAR(out[3], 1.0, 1e-7);
  ref::resize_bilinear_nhwc_f32(in, 1, 2, 1, out, 1, 4, false, 0, 1);
  EXPECT_NEAR(out[0], 0.0, 1e-7);  // clamped at the border
  EXPECT_NEAR(out[1], 0.25, 1e-7);
  EXPECT_NEAR(out[2], 0.75, 1e-7);
  EXPECT_NEAR(out[3], 1.0, 1e-7);
}

TEST(Resize, MatchesPyTorchDefinition) {
  std::mt19937 rng(71);
  struct R {
    int ih, iw, oh, ow;
    bool align;
  };
  const R cases[] = {
      {7, 5, 14, 10, true}, {5, 7, 10, 14, true}, {3, 3, 7, 7, true},   {4, 4, 1, 1, true},
      {1, 1, 3, 4, true},   {6, 6, 6, 6, true},   {8, 10, 16, 20, true}, {7, 5, 11, 3, false},
      {5, 9, 13, 4, false}, {6, 6, 6, 6, false},  {4, 4, 1, 1, false},  {1, 1, 3, 4, false},
      {9, 7, 3, 2, false},  {64, 80, 256, 320, false}, {16, 20, 256, 320, true},
  };
  for (const auto& c : cases) {
    for (int ch : {1, 3, 8}) {
      if (c.oh * c.ow * ch > 100000 && ch != 1) continue;
      auto in = random_vec(c.ih * c.iw * ch, rng);
      std::vector<float> out(c.oh * c.ow * ch + 1, kSentinel);
      ref::resize_bilinear_nhwc_f32(in.data(), c.ih, c.iw, ch, out.data(), c.oh, c.ow, c.align, 0, c.oh);
      ASSERT_TRUE(same_bits(out.back(), kSentinel));
      out.pop_back();
      ASSERT_TRUE(all_close(out, naive_resize(in, c.ih, c.iw, ch, c.oh, c.ow, c.align)))
          << c.ih << "x" << c.iw << " -> " << c.oh << "x" << c.ow << " align " << c.align << " ch " << ch;
    }
  }
}

TEST(Resize, RowRanges) {
  std::mt19937 rng(72);
  for (bool align : {true, false}) {
    const int ih = 5, iw = 6, ch = 3, oh = 11, ow = 9, row = ow * ch;
    auto in = random_vec(ih * iw * ch, rng);
    std::vector<float> full(oh * row, kSentinel), pieces(oh * row, kSentinel), part(oh * row, kSentinel);
    ref::resize_bilinear_nhwc_f32(in.data(), ih, iw, ch, full.data(), oh, ow, align, 0, oh);
    ref::resize_bilinear_nhwc_f32(in.data(), ih, iw, ch, pieces.data(), oh, ow, align, 0, 5);
    ref::resize_bilinear_nhwc_f32(in.data(), ih, iw, ch, pieces.data(), oh, ow, align, 5, oh);
    EXPECT_TRUE(same_bits(full, pieces));
    ref::resize_bilinear_nhwc_f32(in.data(), ih, iw, ch, part.data(), oh, ow, align, 2, 7);
    for (int i = 0; i < oh * row; ++i) {
      const bool inside = i >= 2 * row && i < 7 * row;
      ASSERT_TRUE(same_bits(part[i], inside ? full[i] : kSentinel)) << i;
    }
  }
}

// ==== patchify =====================================================================================

namespace {

struct Image {
  int width, height;
  std::ptrdiff_t stride;
  std::vector<uint8_t> bytes;
};

Image make_image(int width, int height, int extra, std::mt19937& rng) {
  Image im{width, height, static_cast<std::ptrdiff_t>(width) * 3 + extra, {}};
  im.bytes.resize(static_cast<std::size_t>(im.stride) * height);
  std::uniform_int_distribution<int> ub(0, 255);
  for (auto& b : im.bytes) b = static_cast<uint8_t>(ub(rng));
  return im;
}

const float kMean[3] = {0.485f, 0.456f, 0.406f};
const float kStd[3] = {0.229f, 0.224f, 0.225f};

// Per model pixel: the source value of RGB channel c (BGR images store it at byte 2 - c), resized
// by PyTorch's bilinear definition when the sizes differ, normalised.
std::vector<double> naive_patchify(const Image& im, bool bgr, int P, int gh, int gw) {
  const int H = gh * P, W = gw * P;
  std::vector<double> out(static_cast<std::size_t>(gh * gw) * P * P * 3);
  auto px = [&](int y, int x, int c) {
    const int byte = bgr ? 2 - c : c;
    return im.bytes[y * im.stride + x * 3 + byte] / 255.0;
  };
  for (int Y = 0; Y < H; ++Y) {
    for (int X = 0; X < W; ++X) {
      for (int c = 0; c < 3; ++c) {
        double v;
        if (im.width == W && im.height == H) {
          v = px(Y, X, c);
        } else {
          const Tap ty = torch_linear_tap(Y, im.height, H, false);
          const Tap tx = torch_linear_tap(X, im.width, W, false);
          v = ty.l0 * (tx.l0 * px(ty.i0, tx.i0, c) + tx.l1 * px(ty.i0, tx.i1, c)) +
              ty.l1 * (tx.l0 * px(ty.i1, tx.i0, c) + tx.l1 * px(ty.i1, tx.i1, c));
        }
        const int t = (Y / P) * gw + X / P;
        const int col = ((Y % P) * P + X % P) * 3 + c;
        out[static_cast<std::size_t>(t) * P * P * 3 + col] = (v - kMean[c]) / kStd[c];
      }
    }
  }
  return out;
}

ref::PatchifyArgs patch_args(const Image& im, bool bgr, int P, int gh, int gw, float* out) {
  ref::PatchifyArgs a;
  a.image = im.bytes.data();
  a.width = im.width;
  a.height = im.height;
  a.stride = im.stride;
  a.bgr = bgr;
  a.patch = P;
  a.grid_h = gh;
  a.grid_w = gw;
  a.mean = kMean;
  a.std = kStd;
  a.patches = out;
  return a;
}

}  // namespace

TEST(Patchify, MatchesPerPixelFormula) {
  std::mt19937 rng(81);
  struct C {
    int width, height, extra, P, gh, gw;
  };
  const C cases[] = {
      {32, 24, 7, 8, 3, 4},    // exact size, stride > width * 3
      {32, 24, 0, 8, 3, 4},    // exact size, packed rows
      {37, 29, 5, 8, 3, 4},    // downscale, odd sizes
      {20, 13, 1, 8, 3, 4},    // upscale
      {112, 80, 3, 16, 5, 7},  // crocodvo-tiny resolution, exact
      {100, 90, 2, 16, 5, 7},  // width down, height up
  };
  for (const auto& c : cases) {
    Image im = make_image(c.width, c.height, c.extra, rng);
    for (bool bgr : {false, true}) {
      const std::size_t n = static_cast<std::size_t>(c.gh * c.gw) * c.P * c.P * 3;
      std::vector<float> out(n + 1, kSentinel);
      ref::patchify_image(patch_args(im, bgr, c.P, c.gh, c.gw, out.data()), 0, c.gh * c.gw);
      ASSERT_TRUE(same_bits(out.back(), kSentinel));
      out.pop_back();
      ASSERT_TRUE(all_close(out, naive_patchify(im, bgr, c.P, c.gh, c.gw)))
          << c.width << "x" << c.height << " bgr " << bgr;
    }
  }
}

TEST(Patchify, BgrSwapsChannels) {
  // One 2x2 patch; pixel bytes (10, 20, 30) everywhere. RGB reads R=10, BGR reads R=30.
  Image im{2, 2, 6, std::vector<uint8_t>(12)};
  for (int i = 0; i < 4; ++i) {
    im.bytes[i * 3 + 0] = 10;
    im.bytes[i * 3 + 1] = 20;
    im.bytes[i * 3 + 2] = 30;
  }
  float rgb[12], bgr[12];
  ref::patchify_image(patch_args(im, false, 2, 1, 1, rgb), 0, 1);
  ref::patchify_image(patch_args(im, true, 2, 1, 1, bgr), 0, 1);
  EXPECT_NEAR(rgb[0], (10 / 255.0 - kMean[0]) / kStd[0], 1e-5);
  EXPECT_NEAR(rgb[2], (30 / 255.0 - kMean[2]) / kStd[2], 1e-5);
  EXPECT_NEAR(bgr[0], (30 / 255.0 - kMean[0]) / kStd[0], 1e-5);
  EXPECT_NEAR(bgr[1], (20 / 255.0 - kMean[1]) / kStd[1], 1e-5);
  EXPECT_NEAR(bgr[2], (10 / 255.0 - kMean[2]) / kStd[2], 1e-5);
}

TEST(Patchify, RowRanges) {
  std::mt19937 rng(82);
  for (int width : {32, 41}) {  // exact and resized
    Image im = make_image(width, 24, 4, rng);
    const int P = 8, gh = 3, gw = 4, T = gh * gw, row = P * P * 3;
    std::vector<float> full(T * row, kSentinel), pieces(T * row, kSentinel), part(T * row, kSentinel);
    ref::patchify_image(patch_args(im, true, P, gh, gw, full.data()), 0, T);
    for (int t = 0; t < T; t += 5) ref::patchify_image(patch_args(im, true, P, gh, gw, pieces.data()), t, std::min(T, t + 5));
    EXPECT_TRUE(same_bits(full, pieces));
    ref::patchify_image(patch_args(im, true, P, gh, gw, part.data()), 3, 7);
    for (int i = 0; i < T * row; ++i) {
      const bool inside = i >= 3 * row && i < 7 * row;
      ASSERT_TRUE(same_bits(part[i], inside ? full[i] : kSentinel)) << i;
    }
  }
}
