// Tests of the reference kernels: 2-D RoPE (kernels/reference/rope.cc), against naive double-precision
// implementations written from the definitions. Helpers and tolerances: ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
