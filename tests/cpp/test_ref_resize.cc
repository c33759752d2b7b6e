// Tests of the reference kernels: bilinear resize (kernels/reference/resize.cc), against naive
// double-precision implementations written from the definitions. Helpers and tolerances:
// ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
