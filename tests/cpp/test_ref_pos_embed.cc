// Tests of the reference kernels: the cosine positional embedding (kernels/reference/pos_embed.cc),
// against naive double-precision implementations written from the definitions. Helpers and tolerances:
// ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
