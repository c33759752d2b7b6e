// Tests of the reference kernels: LayerNorm and the element-wise ops
// (kernels/reference/norm_elementwise.cc), against naive double-precision implementations written from
// the definitions. Helpers and tolerances: ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
