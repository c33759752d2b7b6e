// Tests of the reference kernels: patchify (kernels/reference/patchify.cc), against naive
// double-precision implementations written from the definitions. Helpers and tolerances:
// ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
