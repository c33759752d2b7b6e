// Tests of the reference kernels: GEMM (kernels/reference/gemm.cc), against naive double-precision
// implementations written from the definitions. Helpers and tolerances: ref_kernels_util.h.
#include "ref_kernels_util.h"

using namespace dvo_ref_test;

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
