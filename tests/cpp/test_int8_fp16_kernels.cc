// The int8 and fp16 Linear kernels of every family that runs on this machine, against the
// reference family (kernels/reference/linear_ref.cc):
//   int8: bit-identical outputs (exact int32 accumulation + the same float epilogue), on random
//         inputs with odd m/n/k, tails, lda/ldc > k/n, accumulate/alpha, null bias, static scales,
//         all-zero rows, rows with a huge dynamic range, extreme +-127 operands;
//   fp16: within a tight float bound of an exact (double) dot product of the same half weights.
// Plus the properties of the shared activation quantisation quantize_row_s8 and of its vector
// twins in the x86 files. docs/KERNELS.md ("int8 and fp16").
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "cpu_flags.h"
#include "dvo/kernels/cpu.h"
#include "dvo/kernels/linear.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {
#if defined(__x86_64__)
void x86_vnni_s8_force_path(int path);  // vnni_s8.cc: 0 auto, 1 zmm, 2 ymm (AVX-VNNI)
float x86_quantize_row_avx2(const float* a, int k, float static_scale, uint8_t xor_mask, uint8_t* q);
float x86_quantize_row_avx512(const float* a, int k, float static_scale, uint8_t* q);  // q + 128
#endif
#if defined(__aarch64__)
void arm_dotprod_f16_force_path(int path);  // dotprod_f16.cc: 0 auto, 1 native fp16, 2 widen
float arm_quantize_row_neon(const float* a, int k, float static_scale, int8_t* q);
#endif
}  // namespace dvo::kernels::detail

namespace {

using dvo::kernels::Family;
using dvo::kernels::PackedLinear;
using dvo::kernels::WeightType;
namespace detail = dvo::kernels::detail;

struct AlignedBuf {
  std::unique_ptr<uint8_t, void (*)(void*)> p{nullptr, std::free};
  explicit AlignedBuf(std::size_t n) : p(static_cast<uint8_t*>(std::aligned_alloc(64, (n + 64) / 64 * 64)), std::free) {
    std::memset(p.get(), 0xCD, (n + 64) / 64 * 64);  // garbage: kernels must not depend on it
  }
  uint8_t* get() const { return p.get(); }
};

// A family variant to test: the family plus an optional forced code path.
struct Variant {
  std::string name;
  Family family;
  int path;  // x86_vnni int8: 0 auto, 1 zmm, 2 ymm; arm_dotprod fp16: 1 native fp16, 2 widen
  bool runs;
  bool fp16_sums = false;  // native fp16 arithmetic: the looser bound of docs/KERNELS.md
};

// `f`: the CPU's features (default: the kernels' detection).
// Every family of the family table (kernels/dispatch.cc) with kernels of its own for t in this
// build, so a new family is tested without editing this file; the families whose kernel has two
// code paths by CPU feature are tested on each path.
std::vector<Variant> variants(WeightType t, const dvo::kernels::CpuFeatures& f = dvo::kernels::cpu_features()) {
  std::vector<Variant> v;
  for (Family fam : dvo::kernels::kAllFamilies) {
    if (fam == Family::kReference || !dvo::kernels::family_has_linear(fam, t)) continue;
    const bool runs = dvo::kernels::family_cpu_check(fam, f);
    const std::string name = dvo::kernels::family_name(fam);
    if (fam == Family::kX86Vnni && t == WeightType::kS8) {
      const bool zmm = f.avx512f && f.avx512bw && f.avx512vl && f.avx512vnni;
      v.push_back({name + "/zmm", fam, 1, runs && zmm});
      v.push_back({name + "/ymm", fam, 2, runs && f.avxvnni});
    } else if ((fam == Family::kArmDotprod || fam == Family::kArmI8mm) && t == WeightType::kF16) {
      // arm_i8mm's fp16 kernel is arm_dotprod's (the family table), with the same two paths.
      v.push_back({name + "/widen", fam, 2, runs});
      v.push_back({name + "/fp16", fam, 1, runs && f.fp16_arith, true});
    } else {
      v.push_back({name, fam, 0, runs});
    }
  }
  return v;
}

void set_path(const Variant& v) {
#if defined(__x86_64__)
  detail::x86_vnni_s8_force_path(v.family == Family::kX86Vnni ? v.path : 0);
#elif defined(__aarch64__)
  detail::arm_dotprod_f16_force_path(v.family == Family::kArmDotprod || v.family == Family::kArmI8mm ? v.path : 0);
#else
  (void)v;
#endif
}

struct PathReset {
  ~PathReset() {
#if defined(__x86_64__)
    detail::x86_vnni_s8_force_path(0);
#elif defined(__aarch64__)
    detail::arm_dotprod_f16_force_path(0);
#endif
  }
};

// Which variants this machine tests (the rest are skipped), printed for the log, and checked: each
// runs exactly when the CPU features the operating system reports (cpu_flags.h, read without the
// kernels' detection) give it what it needs and its kernels are in this build.
TEST(Families, ListWhatRunsHere) {
  dvo::kernels::CpuFeatures os;
  std::string source, error;
  ASSERT_TRUE(dvo_test::os_cpu_features(&os, &source, &error)) << error;
  for (WeightType t : {WeightType::kS8, WeightType::kF16}) {
    const std::vector<Variant> detected = variants(t), reported = variants(t, os);
    ASSERT_EQ(detected.size(), reported.size());
    for (std::size_t i = 0; i < detected.size(); ++i) {
      const Variant& v = detected[i];
      std::printf("  %s %-20s %s\n", t == WeightType::kS8 ? "int8" : "fp16", v.name.c_str(),
                  v.runs ? "runs here" : "not on this CPU / build");
      EXPECT_EQ(v.runs, reported[i].runs) << v.name << ": the kernels' CPU detection and " << source << " disagree";
    }
  }
}

// ---- problem generation ----------------------------------------------------------------------
struct Problem {
  int m = 0, n = 0, k = 0, lda = 0, ldc = 0;
  float alpha = 1.0f;
  bool accumulate = false, bias = true;
  float static_scale = 0.0f;
  int m_begin = 0, m_end = 0;
  std::vector<float> a, b, c0;
  std::vector<int8_t> q;       // int8 weights
  std::vector<float> scales;   // int8 weight scales
  std::vector<uint16_t> h;     // fp16 weights
};

Problem make_problem(std::mt19937& rng, int m, int n, int k, int lda_pad, int ldc_pad, float alpha, bool accumulate,
                     bool bias, float static_scale = 0.0f) {
  Problem p;
  p.m = m;
  p.n = n;
  p.k = k;
  p.lda = k + lda_pad;
  p.ldc = n + ldc_pad;
  p.alpha = alpha;
  p.accumulate = accumulate;
  p.bias = bias;
  p.static_scale = static_scale;
  p.m_begin = 0;
  p.m_end = m;
  std::normal_distribution<float> nd(0.0f, 1.0f);
  std::uniform_int_distribution<int> qd(-127, 127);
  p.a.resize(std::size_t(m) * p.lda);
  for (auto& x : p.a) x = nd(rng) * 3.0f;
  p.b.resize(n);
  for (auto& x : p.b) x = nd(rng);
  p.c0.resize(std::size_t(m) * p.ldc);
  for (auto& x : p.c0) x = nd(rng);
  p.q.resize(std::size_t(n) * k);
  for (auto& x : p.q) x = static_cast<int8_t>(qd(rng));
  p.scales.resize(n);
  for (auto& x : p.scales) x = std::exp(nd(rng)) * 0.01f;
  p.h.resize(std::size_t(n) * k);
  for (auto& x : p.h) x = detail::float_to_half(nd(rng) * 0.1f);
  return p;
}

// Runs one family on the problem; returns the whole c matrix (padding columns included).
std::vector<float> run(const Problem& p, Family fam, WeightType t, bool use_view = false) {
  const void* wsrc = t == WeightType::kS8 ? static_cast<const void*>(p.q.data()) : static_cast<const void*>(p.h.data());
  const std::size_t bytes = dvo::kernels::packed_linear_bytes(fam, t, p.n, p.k);
  AlignedBuf packed(bytes);
  PackedLinear w;
  dvo::kernels::pack_linear(fam, t, wsrc, p.scales.data(), p.bias ? p.b.data() : nullptr, p.n, p.k, packed.get(), &w);
  EXPECT_EQ(w.family, fam);
  if (use_view) {
    PackedLinear v;
    EXPECT_TRUE(dvo::kernels::view_packed_linear(fam, t, packed.get(), p.bias ? p.b.data() : nullptr, p.n, p.k, &v));
    EXPECT_EQ(v.weights, w.weights);
    EXPECT_EQ(v.scales, w.scales);
    EXPECT_EQ(v.col_sums, w.col_sums);
    w = v;
  }
  w.act.static_scale = p.static_scale;
  const int rows = p.m_end - p.m_begin;
  const std::size_t sbytes = dvo::kernels::linear_scratch_bytes(w, rows);
  AlignedBuf scratch(sbytes);
  std::vector<float> c = p.c0;
  dvo::kernels::linear_run(w, p.a.data(), p.lda, c.data(), p.ldc, p.alpha, p.accumulate, p.m_begin, p.m_end,
                           scratch.get());
  return c;
}

::testing::AssertionResult bits_equal(const std::vector<float>& got, const std::vector<float>& want, const Problem& p) {
  for (std::size_t i = 0; i < want.size(); ++i) {
    uint32_t g, w;
    std::memcpy(&g, &got[i], 4);
    std::memcpy(&w, &want[i], 4);
    if (g != w)
      return ::testing::AssertionFailure()
             << "element (" << i / p.ldc << ", " << i % p.ldc << ") of m=" << p.m << " n=" << p.n << " k=" << p.k
             << ": got " << got[i] << ", reference " << want[i];
  }
  return ::testing::AssertionSuccess();
}

// ---- quantize_row_s8 ---------------------------------------------------------------------------
TEST(QuantizeRowS8, RoundsHalfToEvenAndClamps) {
  // amax = 127 makes inv exactly 1: q = nearbyint(x).
  const std::vector<float> a = {127.0f, 0.5f, 1.5f, 2.5f, -0.5f, -1.5f, -2.5f, 3.49f, -126.5f, -127.0f};
  const std::vector<int> want = {127, 0, 2, 2, 0, -2, -2, 3, -126, -127};
  std::vector<int8_t> q(a.size());
  const float s = detail::quantize_row_s8(a.data(), int(a.size()), 0.0f, q.data());
  EXPECT_EQ(s, 1.0f);
  for (std::size_t i = 0; i < a.size(); ++i) EXPECT_EQ(q[i], want[i]) << i;
  // A static scale: values beyond +-127 steps clamp to +-127 (never -128).
  const std::vector<float> b = {1000.0f, -1000.0f, 0.25f, 0.75f, -0.75f};
  std::vector<int8_t> qb(b.size());
  EXPECT_EQ(detail::quantize_row_s8(b.data(), int(b.size()), 0.5f, qb.data()), 0.5f);
  const std::vector<int> wb = {127, -127, 0, 2, -2};  // 0.25/0.5 = 0.5 -> 0; 0.75/0.5 = 1.5 -> 2
  for (std::size_t i = 0; i < b.size(); ++i) EXPECT_EQ(qb[i], wb[i]) << i;
}

TEST(QuantizeRowS8, ZeroRowHasScaleOne) {
  std::vector<float> a(37, 0.0f);
  a[5] = -0.0f;
  std::vector<int8_t> q(a.size(), 99);
  EXPECT_EQ(detail::quantize_row_s8(a.data(), int(a.size()), 0.0f, q.data()), 1.0f);
  for (int8_t v : q) EXPECT_EQ(v, 0);
}

TEST(QuantizeRowS8, DynamicScaleMapsTheMaximumTo127) {
  std::mt19937 rng(7);
  std::normal_distribution<float> nd(0.0f, 10.0f);
  std::vector<float> a(301);
  for (auto& x : a) x = nd(rng);
  a[100] = -80.0f;  // the largest magnitude
  std::vector<int8_t> q(a.size());
  const float s = detail::quantize_row_s8(a.data(), int(a.size()), 0.0f, q.data());
  EXPECT_EQ(s, 80.0f / 127.0f);
  EXPECT_EQ(q[100], -127);
  for (std::size_t i = 0; i < a.size(); ++i) EXPECT_LE(std::fabs(a[i] - s * q[i]), s * 0.5f * 1.0001f) << i;
}

// Rows that exercise quantize_row_s8: ordinary, huge dynamic range, exact .5 ties, zeros, tiny.
std::vector<float> twin_row(std::mt19937& rng, int trial) {
  std::normal_distribution<float> nd(0.0f, 1.0f);
  std::uniform_real_distribution<float> ud(-4.0f, 4.0f);
  const int k = 1 + int(rng() % 300);
  std::vector<float> a(k);
  const int kind = trial % 5;
  for (auto& x : a) {
    if (kind == 0) x = nd(rng);
    if (kind == 1) x = std::ldexp(nd(rng), int(rng() % 120) - 60);       // huge dynamic range
    if (kind == 2) x = std::round(ud(rng) * 8.0f) / 8.0f * 127.0f / 4.0f;  // many exact ties
    if (kind == 3) x = 0.0f;
    if (kind == 4) x = nd(rng) * 1e-38f;                                   // subnormal territory
  }
  if (kind == 2) a[0] = 127.0f;  // inv = 1
  return a;
}

// The SIMD files quantise with vector twins of quantize_row_s8: the same integers and scales.
TEST(QuantizeRowS8, VectorTwinsAreBitIdentical) {
  const auto& f = dvo::kernels::cpu_features();
  (void)f;
  std::mt19937 rng(3);
  for (int trial = 0; trial < 400; ++trial) {
    const std::vector<float> a = twin_row(rng, trial);
    const int k = int(a.size());
    const float st = (trial % 7 == 0) ? 0.03f : 0.0f;
    std::vector<int8_t> want(k);
    const float ws = detail::quantize_row_s8(a.data(), k, st, want.data());
#if defined(__x86_64__)
    if (f.avx2) {
      std::vector<uint8_t> q(k), u(k);
      EXPECT_EQ(detail::x86_quantize_row_avx2(a.data(), k, st, 0, q.data()), ws);
      EXPECT_EQ(detail::x86_quantize_row_avx2(a.data(), k, st, 0x80, u.data()), ws);
      for (int i = 0; i < k; ++i) {
        ASSERT_EQ(int8_t(q[i]), want[i]) << "trial " << trial << " i " << i;
        ASSERT_EQ(int(u[i]), want[i] + 128) << "trial " << trial << " i " << i;
      }
    }
    if (f.avx512f && f.avx512bw && f.avx512vl) {
      std::vector<uint8_t> u(k);
      EXPECT_EQ(detail::x86_quantize_row_avx512(a.data(), k, st, u.data()), ws);
      for (int i = 0; i < k; ++i) ASSERT_EQ(int(u[i]), want[i] + 128) << "trial " << trial << " i " << i;
    }
#endif
#if defined(__aarch64__)
    std::vector<int8_t> q(k);
    EXPECT_EQ(detail::arm_quantize_row_neon(a.data(), k, st, q.data()), ws);
    for (int i = 0; i < k; ++i) ASSERT_EQ(q[i], want[i]) << "trial " << trial << " i " << i;
#endif
  }
}

// ---- int8 kernels: bit-identical to the reference ---------------------------------------------
struct Shape {
  int m, n, k, lda_pad, ldc_pad;
};
const Shape kShapes[] = {
    {1, 1, 1, 0, 0},    {1, 16, 4, 0, 0},   {3, 17, 5, 2, 1},     {7, 33, 13, 3, 5},   {6, 64, 64, 0, 0},
    {13, 100, 67, 1, 7}, {5, 15, 3, 0, 0},  {20, 130, 258, 6, 2}, {64, 96, 768, 0, 0}, {11, 49, 255, 1, 0},
    {2, 300, 31, 0, 3}, {64, 31, 1031, 9, 1}, {9, 80, 2, 0, 0},
};

TEST(Int8Kernels, BitIdenticalToReferenceOnRandomProblems) {
  PathReset reset;
  int tested = 0;
  for (const Variant& v : variants(WeightType::kS8)) {
    if (!v.runs) continue;
    set_path(v);
    std::mt19937 rng(42);
    int idx = 0;
    for (const Shape& s : kShapes) {
      for (int mode = 0; mode < 4; ++mode, ++idx) {
        const float alpha = mode == 0 ? 1.0f : mode == 1 ? 0.5f : mode == 2 ? -2.0f : 0.125f;
        const bool accumulate = mode & 1, bias = mode != 2;
        const float st = mode == 3 ? 0.02f : 0.0f;
        Problem p = make_problem(rng, s.m, s.n, s.k, s.lda_pad, s.ldc_pad, alpha, accumulate, bias, st);
        const auto want = run(p, Family::kReference, WeightType::kS8);
        const auto got = run(p, v.family, WeightType::kS8, /*use_view=*/idx % 2 == 1);
        ASSERT_TRUE(bits_equal(got, want, p)) << v.name << " mode " << mode;
      }
    }
    ++tested;
  }
  if (!tested) GTEST_SKIP() << "no SIMD int8 family runs on this CPU";
}

TEST(Int8Kernels, ZeroRowsHugeRangesAndExtremeOperands) {
  PathReset reset;
  int tested = 0;
  for (const Variant& v : variants(WeightType::kS8)) {
    if (!v.runs) continue;
    set_path(v);
    std::mt19937 rng(5);
    for (int trial = 0; trial < 6; ++trial) {
      Problem p = make_problem(rng, 19, 70, 301, 3, 2, trial % 2 ? -1.0f : 1.0f, trial % 3 == 0, trial % 2 == 0);
      for (int i = 0; i < p.k; ++i) p.a[std::size_t(2) * p.lda + i] = 0.0f;            // all-zero row: scale 1
      for (int i = 0; i < p.k; ++i) p.a[std::size_t(5) * p.lda + i] = std::ldexp(1.0f, int(rng() % 200) - 100);
      p.a[std::size_t(5) * p.lda + 7] = -3e38f;                                         // huge range
      for (int i = 0; i < p.k; ++i) p.a[std::size_t(8) * p.lda + i] = (i % 2 ? 1.0f : -1.0f);  // +-127 after quant
      for (int j = 0; j < p.n; ++j)                                                       // +-127 weights
        for (int i = 0; i < p.k; ++i) p.q[std::size_t(j) * p.k + i] = static_cast<int8_t>(((i + j) % 3) ? 127 : -127);
      const auto want = run(p, Family::kReference, WeightType::kS8);
      const auto got = run(p, v.family, WeightType::kS8);
      ASSERT_TRUE(bits_equal(got, want, p)) << v.name << " trial " << trial;
    }
    ++tested;
  }
  if (!tested) GTEST_SKIP() << "no SIMD int8 family runs on this CPU";
}

TEST(Int8Kernels, AnyRowSplitGivesTheSameBits) {
  PathReset reset;
  for (const Variant& v : variants(WeightType::kS8)) {
    if (!v.runs) continue;
    set_path(v);
    std::mt19937 rng(9);
    Problem p = make_problem(rng, 37, 90, 200, 0, 0, 1.0f, false, true);
    const auto whole = run(p, v.family, WeightType::kS8);
    std::vector<float> pieces = p.c0;
    for (int m0 = 0; m0 < p.m;) {
      const int m1 = std::min(p.m, m0 + 1 + int(rng() % 9));
      Problem q = p;
      q.m_begin = m0;
      q.m_end = m1;
      const auto part = run(q, v.family, WeightType::kS8);
      std::copy(part.begin() + std::size_t(m0) * p.ldc, part.begin() + std::size_t(m1) * p.ldc,
                pieces.begin() + std::size_t(m0) * p.ldc);
      m0 = m1;
    }
    ASSERT_TRUE(bits_equal(pieces, whole, p)) << v.name;
  }
}

TEST(Int8Kernels, RowsOutsideTheRangeAreUntouched) {
  PathReset reset;
  for (const Variant& v : variants(WeightType::kS8)) {
    if (!v.runs) continue;
    set_path(v);
    std::mt19937 rng(11);
    Problem p = make_problem(rng, 12, 40, 50, 0, 3, 1.0f, true, true);
    p.m_begin = 3;
    p.m_end = 10;
    const auto want = run(p, Family::kReference, WeightType::kS8);
    const auto got = run(p, v.family, WeightType::kS8);
    ASSERT_TRUE(bits_equal(got, want, p)) << v.name;
    for (int r = 0; r < p.m; ++r)
      for (int j = 0; j < p.ldc; ++j) {
        const std::size_t i = std::size_t(r) * p.ldc + j;
        if (r < p.m_begin || r >= p.m_end || j >= p.n) {
          EXPECT_EQ(got[i], p.c0[i]) << v.name << " " << r << "," << j;
        }
      }
  }
}

// ---- fp16 kernels: a tight float bound ----------------------------------------------------------
// |got - exact| <= (k + 4) * 2^-24 * (|alpha| * (sum_i |a_i w_i| + |b|) + |c0|) + tiny, where
// `exact` is computed in double from the same half weights (a standard forward error bound for a
// k-term float dot product plus the epilogue's three roundings). The reference obeys the same
// bound, so the families agree with it to within twice that.
// The native fp16 path of arm_dotprod (fp16 activations, fused fp16 sums of kBlock = 16 terms,
// flushed to fp32) has the bound (2 + 16) * 2^-11 * sum |a_i w_i| instead.
TEST(F16Kernels, WithinFloatRoundingOfTheExactResult) {
  PathReset reset;
  int tested = 0;
  for (const Variant& v : variants(WeightType::kF16)) {
    if (!v.runs) continue;
    set_path(v);
    std::mt19937 rng(21);
    double worst_rel = 0;
    for (const Shape& s : kShapes) {
      for (int mode = 0; mode < 3; ++mode) {
        const float alpha = mode == 0 ? 1.0f : mode == 1 ? 0.5f : -2.0f;
        Problem p = make_problem(rng, s.m, s.n, s.k, s.lda_pad, s.ldc_pad, alpha, mode == 1, mode != 2);
        const auto got = run(p, v.family, WeightType::kF16, mode == 1);
        const auto ref = run(p, Family::kReference, WeightType::kF16);
        std::vector<float> wf(p.h.size());
        for (std::size_t i = 0; i < wf.size(); ++i) wf[i] = detail::half_to_float(p.h[i]);
        double num = 0, den = 0;
        for (int r = 0; r < p.m; ++r)
          for (int j = 0; j < p.n; ++j) {
            double dot = 0, mag = 0;
            for (int i = 0; i < p.k; ++i) {
              const double t = double(p.a[std::size_t(r) * p.lda + i]) * wf[std::size_t(j) * p.k + i];
              dot += t;
              mag += std::fabs(t);
            }
            const double bias = p.bias ? p.b[j] : 0.0;
            const double c0 = p.accumulate ? p.c0[std::size_t(r) * p.ldc + j] : 0.0;
            const double exact = alpha * (dot + bias) + c0;
            const double unit = v.fp16_sums ? 18 * std::ldexp(1.0, -11) * mag + (p.k + 4) * std::ldexp(1.0, -24) * mag
                                            : (p.k + 4) * std::ldexp(1.0, -24) * mag;
            const double bound = std::fabs(alpha) * (unit + 4 * std::ldexp(1.0, -24) * std::fabs(bias)) +
                                 4 * std::ldexp(1.0, -24) * std::fabs(c0) + 1e-30;
            const std::size_t i = std::size_t(r) * p.ldc + j;
            ASSERT_LE(std::fabs(got[i] - exact), bound) << v.name << " m=" << p.m << " n=" << p.n << " k=" << p.k
                                                        << " at " << r << "," << j;
            ASSERT_LE(std::fabs(got[i] - ref[i]), 2 * bound) << v.name;
            num += (got[i] - exact) * (got[i] - exact);
            den += exact * exact;
          }
        if (den > 0) worst_rel = std::max(worst_rel, std::sqrt(num / den));
        for (int r = 0; r < p.m; ++r)  // padding columns untouched
          for (int j = p.n; j < p.ldc; ++j)
            EXPECT_EQ(got[std::size_t(r) * p.ldc + j], p.c0[std::size_t(r) * p.ldc + j]);
      }
    }
    std::printf("  %s: worst relative L2 error vs the exact result %.2e\n", v.name.c_str(), worst_rel);
    EXPECT_LT(worst_rel, v.fp16_sums ? 1e-3 : 1e-6) << v.name;  // relative L2 against the exact result
    ++tested;
  }
  if (!tested) GTEST_SKIP() << "no SIMD fp16 family runs on this CPU";
}

TEST(F16Kernels, AnyRowSplitGivesTheSameBits) {
  PathReset reset;
  for (const Variant& v : variants(WeightType::kF16)) {
    if (!v.runs) continue;
    set_path(v);
    std::mt19937 rng(23);
    Problem p = make_problem(rng, 29, 70, 130, 1, 1, 1.0f, false, true);
    const auto whole = run(p, v.family, WeightType::kF16);
    std::vector<float> pieces = p.c0;
    for (int m0 = 0; m0 < p.m;) {
      const int m1 = std::min(p.m, m0 + 1 + int(rng() % 11));
      Problem q = p;
      q.m_begin = m0;
      q.m_end = m1;
      const auto part = run(q, v.family, WeightType::kF16);
      std::copy(part.begin() + std::size_t(m0) * p.ldc, part.begin() + std::size_t(m1) * p.ldc,
                pieces.begin() + std::size_t(m0) * p.ldc);
      m0 = m1;
    }
    ASSERT_TRUE(bits_equal(pieces, whole, p)) << v.name;
  }
}

// Half conversions used by the converter's F16 tensors and the fp16 families.
TEST(HalfConversion, RoundTripsEveryHalfAndRoundsToNearestEven) {
  for (uint32_t h = 0; h < 0x10000; ++h) {
    const uint16_t x = static_cast<uint16_t>(h);
    const float f = detail::half_to_float(x);
    if (std::isnan(f)) continue;
    ASSERT_EQ(detail::float_to_half(f), x) << std::hex << h;
  }
  EXPECT_EQ(detail::float_to_half(1.0f + std::ldexp(1.0f, -11)), 0x3C00);  // tie -> even
  EXPECT_EQ(detail::float_to_half(1.0f + 3 * std::ldexp(1.0f, -11)), 0x3C02);
  EXPECT_EQ(detail::float_to_half(70000.0f), 0x7C00);
}

}  // namespace
