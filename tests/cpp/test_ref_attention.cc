// Tests of the reference kernels: attention (kernels/reference/attention.cc), against naive
// double-precision implementations written from the definitions. Helpers and tolerances:
// ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
