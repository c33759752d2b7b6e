// Tests of the reference kernels: conv2d and conv transpose (kernels/reference/conv.cc), against naive
// double-precision implementations written from the definitions. Helpers and tolerances:
// ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
