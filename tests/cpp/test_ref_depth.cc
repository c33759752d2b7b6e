// Tests of the reference kernels: the disparity-to-depth head output (kernels/reference/depth.cc),
// against naive double-precision implementations written from the definitions. Helpers and tolerances:
// ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
