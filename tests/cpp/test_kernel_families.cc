// Tests of the kernel families' fp32 Linear kernels and their 3x3 / strided convolutions (fp32 and
// fp16 weights) — kernels/include/dvo/kernels/linear.h — against naive double-precision
// implementations written here and against the reference family.
//
// Every family this machine runs is tested; a family the CPU (or this build) lacks is skipped with
// GTEST_SKIP and the reason. The first test checks which families run here against the CPU flags
// the operating system reports, and prints them.
//
// Tolerance. Element (m, j) of a Linear is compared with the exact value E (double) relative to
//   S = |alpha| * (sum_i |a[m][i] * w[j][i]| + |bias[j]|) + (accumulate ? |c_old| : 0):
//   |got - E| <= 1e-5 * S.
// S is the scale of the terms that are summed; a per-element error relative to |E| alone is not
// meaningful when terms cancel (E ~ 0 while the terms are O(1)). For data of one sign S = |E|, so
// the bound is the plain per-element relative error; the Positive* tests use such data up to
// K = 3072. Why 1e-5: an fp32 FMA chain of length K has a worst-case error of about K * 2^-24 * S
// (1.8e-4 at K = 3072), but rounding errors do not all have one sign. Observed on x86 (a single
// FMA chain per element): <= 3e-6 * S with one-signed data at K = 3072 (the reference, with 4
// partial sums, <= 8e-7), <= 5e-7 * S with mixed signs; 1e-5 keeps a 3x margin at K = 3072 while a
// missing, doubled or misplaced term (>= S / K, 3e-4 * S at K = 3072) is far outside it.
// The same bound (doubled: both sides round) holds against the reference family.
//
// Bit-exactness: any split of the rows (linear) or output rows (conv) gives identical bits; rows,
// columns and padding outside the written range keep a sentinel bit pattern. x86_avx2 and x86_vnni
// (and x86_vnni's AVX2 path for CPUs without AVX-512) run the same FMA chain per element, so they
// agree bit for bit (docs/KERNELS.md, "Kernel families").
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "cpu_flags.h"
#include "dvo/dvo.h"
#include "dvo/kernels/cpu.h"
#include "dvo/kernels/linear.h"
#include "dvo/kernels/reference.h"
#include "internal/impl.h"

namespace dk = dvo::kernels;
using dk::Family;
using dk::WeightType;

#if defined(__x86_64__)
namespace dvo::kernels::detail {
// kernels/x86/avx2_f32.cc: the AVX2 driver x86_vnni uses on CPUs with AVX-VNNI but no AVX-512.
void x86_avx2_f32_gemm(const float* packed, int panel_width, int n, int k, const float* bias, const float* a,
                       int lda, float* c, int ldc, float alpha, bool accumulate, int m_begin, int m_end);
}  // namespace dvo::kernels::detail
#endif

namespace {

constexpr double kTol = 1e-5;
constexpr uint32_t kSentinelBits = 0x7fc0beefu;  // a quiet NaN no kernel produces

// The families the tests below run on: every row of the family table (kernels/dispatch.cc) that
// has kernels in this build, so a new family is tested without editing this file.
std::vector<Family> families_in_this_build() {
  std::vector<Family> v;
  for (Family f : dk::kAllFamilies)
    if (dk::family_has_linear(f, WeightType::kF32)) v.push_back(f);
  return v;
}

// What a build for this architecture must contain, written independently of the table:
// the reference and this architecture's SIMD families (ReportWhichRun checks the two agree).
std::vector<Family> families_of_this_arch() {
  std::vector<Family> v{Family::kReference};
#if defined(__x86_64__)
  v.push_back(Family::kX86Avx2);
  v.push_back(Family::kX86Vnni);
#elif defined(__aarch64__)
  v.push_back(Family::kArmNeon);
  v.push_back(Family::kArmDotprod);
  v.push_back(Family::kArmI8mm);
#endif
  return v;
}

float sentinel() {
  float f;
  std::memcpy(&f, &kSentinelBits, sizeof f);
  return f;
}
bool is_sentinel(float f) {
  uint32_t b;
  std::memcpy(&b, &f, sizeof b);
  return b == kSentinelBits;
}
bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

std::vector<float> random_vec(std::size_t n, std::mt19937& rng, float lo = -1.0f, float hi = 1.0f) {
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (float& x : v) x = u(rng);
  return v;
}

// 64-byte aligned bytes with a guard zone after `bytes`, to catch writes past the end.
class Aligned {
 public:
  explicit Aligned(std::size_t bytes) : bytes_(bytes) {
    const std::size_t total = (bytes + kGuard + 63) / 64 * 64;
    p_ = static_cast<uint8_t*>(std::aligned_alloc(64, total));
    std::memset(p_, 0xA5, total);
  }
  ~Aligned() { std::free(p_); }
  Aligned(const Aligned&) = delete;
  Aligned& operator=(const Aligned&) = delete;
  void* get() const { return p_; }
  bool guard_intact() const {
    for (std::size_t i = 0; i < kGuard; ++i)
      if (p_[bytes_ + i] != 0xA5) return false;
    return true;
  }

 private:
  static constexpr std::size_t kGuard = 256;
  uint8_t* p_;
  std::size_t bytes_;
};

std::string family_label(Family f) { return dk::family_name(f); }

// ---- Linear: problem, naive double, checks -------------------------------------------------------
struct LinearCase {
  int m = 1, n = 1, k = 1;
  int lda = 0, ldc = 0;  // 0: k, n
  float alpha = 1.0f;
  bool accumulate = false;
  bool bias = true;
  bool positive = false;  // data of one sign: S == |exact|
  uint32_t seed = 1;
};

std::string describe(const LinearCase& c) {
  char b[200];
  std::snprintf(b, sizeof b, "m=%d n=%d k=%d lda=%d ldc=%d alpha=%g acc=%d bias=%d", c.m, c.n, c.k, c.lda, c.ldc,
                c.alpha, int(c.accumulate), int(c.bias));
  return b;
}

struct LinearData {
  LinearCase c;
  int lda, ldc;
  std::vector<float> a, w, bias, c0;  // c0: the output buffer's initial contents (accumulate)
};

LinearData make_linear(const LinearCase& c) {
  LinearData d;
  d.c = c;
  d.lda = c.lda ? c.lda : c.k;
  d.ldc = c.ldc ? c.ldc : c.n;
  std::mt19937 rng(c.seed);
  const float lo = c.positive ? 0.25f : -1.0f;
  d.a = random_vec(std::size_t(c.m) * d.lda, rng, lo, 1.0f);
  d.w = random_vec(std::size_t(c.n) * c.k, rng, lo, 1.0f);
  if (c.bias) d.bias = random_vec(c.n, rng, lo, 1.0f);
  d.c0 = random_vec(std::size_t(c.m) * d.ldc, rng, lo, 1.0f);
  // Padding columns of c (j >= n) hold the sentinel: no kernel may touch them.
  for (int r = 0; r < c.m; ++r)
    for (int j = c.n; j < d.ldc; ++j) d.c0[std::size_t(r) * d.ldc + j] = sentinel();
  return d;
}

// Exact values and scales of rows [b, e) (row-major [e-b][n]).
void naive_linear(const LinearData& d, int b, int e, std::vector<double>* exact, std::vector<double>* scale) {
  const LinearCase& c = d.c;
  exact->assign(std::size_t(e - b) * c.n, 0.0);
  scale->assign(std::size_t(e - b) * c.n, 0.0);
  for (int r = b; r < e; ++r) {
    const float* ar = d.a.data() + std::size_t(r) * d.lda;
    for (int j = 0; j < c.n; ++j) {
      const float* wj = d.w.data() + std::size_t(j) * c.k;
      double s = 0, sa = 0;
      for (int i = 0; i < c.k; ++i) {
        const double p = double(ar[i]) * double(wj[i]);
        s += p;
        sa += std::fabs(p);
      }
      if (c.bias) {
        s += d.bias[j];
        sa += std::fabs(d.bias[j]);
      }
      double v = double(c.alpha) * s, sc = std::fabs(double(c.alpha)) * sa;
      if (c.accumulate) {
        const double old = d.c0[std::size_t(r) * d.ldc + j];
        v += old;
        sc += std::fabs(old);
      }
      (*exact)[std::size_t(r - b) * c.n + j] = v;
      (*scale)[std::size_t(r - b) * c.n + j] = sc;
    }
  }
}

struct Packed {
  std::unique_ptr<Aligned> mem;
  dk::PackedLinear w;
};

Packed pack(Family f, const LinearData& d) {
  Packed p;
  const std::size_t bytes = dk::packed_linear_bytes(f, WeightType::kF32, d.c.n, d.c.k);
  EXPECT_EQ(bytes % 64, 0u) << family_label(f);
  p.mem = std::make_unique<Aligned>(bytes);
  dk::pack_linear(f, WeightType::kF32, d.w.data(), nullptr, d.c.bias ? d.bias.data() : nullptr, d.c.n, d.c.k,
                  p.mem->get(), &p.w);
  EXPECT_TRUE(p.mem->guard_intact()) << family_label(f) << ": pack_linear wrote past packed_linear_bytes";
  return p;
}

// Runs rows [b, e) into a copy of c0 and returns the whole buffer.
std::vector<float> run_linear(const dk::PackedLinear& w, const LinearData& d, int b, int e,
                              std::vector<float> out = {}) {
  if (out.empty()) out = d.c0;
  const std::size_t sb = dk::linear_scratch_bytes(w, std::max(1, e - b));
  Aligned scratch(sb);
  dk::linear_run(w, d.a.data(), d.lda, out.data(), d.ldc, d.c.alpha, d.c.accumulate, b, e, scratch.get());
  EXPECT_TRUE(scratch.guard_intact()) << "linear_run wrote past linear_scratch_bytes";
  return out;
}

// got (the whole ldc buffer) against the exact values of rows [b, e); rows outside [b, e) and
// padding columns must equal c0 bit for bit.
::testing::AssertionResult check_linear(const LinearData& d, const std::vector<float>& got, int b, int e,
                                        const std::vector<double>& exact, const std::vector<double>& scale,
                                        double tol = kTol) {
  const LinearCase& c = d.c;
  int bad = 0;
  double worst = 0;
  std::string msg;
  for (int r = 0; r < c.m; ++r) {
    for (int j = 0; j < d.ldc; ++j) {
      const std::size_t o = std::size_t(r) * d.ldc + j;
      if (r < b || r >= e || j >= c.n) {
        if (std::memcmp(&got[o], &d.c0[o], sizeof(float)) != 0) {
          if (bad++ < 5) msg += "\n  touched outside the range: row " + std::to_string(r) + " col " + std::to_string(j);
        }
        continue;
      }
      const std::size_t x = std::size_t(r - b) * c.n + j;
      const double err = std::fabs(double(got[o]) - exact[x]);
      const double lim = tol * scale[x];
      if (scale[x] > 0) worst = std::max(worst, err / scale[x]);
      if (!(err <= lim)) {  // catches NaN
        if (bad++ < 5) {
          msg += "\n  [" + std::to_string(r) + "][" + std::to_string(j) + "] got " + std::to_string(got[o]) +
                 " want " + std::to_string(exact[x]) + " scale " + std::to_string(scale[x]);
        }
      }
    }
  }
  if (bad) return ::testing::AssertionFailure() << bad << " bad elements (" << describe(c) << ")" << msg;
  return ::testing::AssertionSuccess() << "worst error / scale " << worst;
}

// S for every element, computed by the reference family on |a|, |w|, |bias|, |alpha|, |c_old|.
std::vector<float> abs_scale(const LinearData& d) {
  LinearData ad = d;
  for (float& x : ad.a) x = std::fabs(x);
  for (float& x : ad.w) x = std::fabs(x);
  for (float& x : ad.bias) x = std::fabs(x);
  for (float& x : ad.c0) x = std::fabs(x);
  ad.c.alpha = std::fabs(d.c.alpha);
  const Packed r = pack(Family::kReference, ad);
  return run_linear(r.w, ad, 0, d.c.m);
}

class FamilyTest : public ::testing::TestWithParam<Family> {
 protected:
  void SetUp() override {
    if (!dk::family_runs_here(GetParam()))
      GTEST_SKIP() << family_label(GetParam()) << " does not run here (CPU or build lacks it)";
  }
};

std::string param_name(const ::testing::TestParamInfo<Family>& info) { return dk::family_name(info.param); }

// ---- which families run -----------------------------------------------------------------------------
// What the dispatcher reports, checked: the families that run here are exactly those of this
// architecture (all in every build for it) whose CPU features the operating system reports
// (cpu_flags.h, read without the kernels' detection); the reference always runs; best_family()
// runs and is the first that runs in the order of preference; every family name round-trips
// through parse_family; a model opened with DVO_KERNELS_AUTO runs on best_family().
TEST(KernelFamilies, ReportWhichRun) {
  std::string ran, skipped;
  for (Family f : dk::kAllFamilies) (dk::family_runs_here(f) ? ran : skipped) += std::string(" ") + dk::family_name(f);
  std::printf("[ families ] run here:%s; skipped:%s; best: %s\n", ran.empty() ? " none" : ran.c_str(),
              skipped.empty() ? " none" : skipped.c_str(), dk::family_name(dk::best_family()));

  dk::CpuFeatures os;
  std::string source, error;
  ASSERT_TRUE(dvo_test::os_cpu_features(&os, &source, &error)) << error;
  const std::vector<Family> built = families_of_this_arch();
  EXPECT_EQ(families_in_this_build(), built) << "the family table's kernels are not this architecture's";
  EXPECT_TRUE(dk::family_runs_here(Family::kReference));
  for (int i = 0; i < dk::kNumFamilies; ++i) {
    const Family f = static_cast<Family>(i);
    const bool in_build = std::find(built.begin(), built.end(), f) != built.end();
    EXPECT_EQ(dk::family_runs_here(f), in_build && dvo_test::cpu_has_what_family_needs(f, os))
        << dk::family_name(f) << ": the dispatcher and " << source << " disagree";
    Family back = Family::kReference;
    EXPECT_TRUE(dk::parse_family(dk::family_name(f), &back)) << dk::family_name(f);
    EXPECT_EQ(back, f) << dk::family_name(f);
  }
  Family unchanged = Family::kX86Avx2;
  EXPECT_FALSE(dk::parse_family("unknown", &unchanged));
  EXPECT_FALSE(dk::parse_family(nullptr, &unchanged));
  EXPECT_EQ(unchanged, Family::kX86Avx2);

  // The order of preference (docs/KERNELS.md): the fastest first, the reference last.
  const Family preference[] = {Family::kX86Vnni,  Family::kX86Avx2, Family::kArmI8mm,
                               Family::kArmDotprod, Family::kArmNeon, Family::kReference};
  Family want_best = Family::kReference;
  for (Family f : preference) {
    if (dk::family_runs_here(f)) {
      want_best = f;
      break;
    }
  }
  const Family best = dk::best_family();
  EXPECT_TRUE(dk::family_runs_here(best)) << dk::family_name(best);
  EXPECT_EQ(best, want_best) << dk::family_name(best) << " vs " << dk::family_name(want_best);

  // DVO_KERNELS would override AUTO: unset for the open, restored after.
  const char* env = std::getenv("DVO_KERNELS");
  const bool had_env = env != nullptr;
  const std::string saved = had_env ? env : "";
  unsetenv("DVO_KERNELS");
  dvo_model_options options = dvo_model_default_options();
  options.kernels = DVO_KERNELS_AUTO;
  dvo_model* model = nullptr;
  const std::string path = std::string(DVO_GOLDEN_DIR) + "/dvo-rope/model.dvo";
  const dvo_status opened = dvo_model_open_file_ex(path.c_str(), &options, &model);
  if (had_env) setenv("DVO_KERNELS", saved.c_str(), 1);
  ASSERT_EQ(opened, DVO_OK) << path << ": " << dvo_last_error();
  dvo_model_info info;
  const dvo_status got_info = dvo_model_get_info(model, &info);
  dvo_model_close(model);
  ASSERT_EQ(got_info, DVO_OK) << dvo_last_error();
  EXPECT_STREQ(info.kernels, dk::family_name(best));
}

// ---- fp32 Linear ---------------------------------------------------------------------------------
class LinearF32 : public FamilyTest {};

// Every combination of m, n, k from the size list, with the options (padding, alpha, accumulate,
// bias) varied across combinations; against the double naive and the reference family.
TEST_P(LinearF32, SizeGrid) {
  const Family f = GetParam();
  const int ms[] = {1, 2, 3, 7, 15, 16, 17, 31, 33, 64, 100};
  const int ns[] = {1, 2, 3, 7, 15, 16, 17, 31, 33, 64, 100, 257};
  const int ks[] = {1, 2, 3, 7, 15, 16, 17, 31, 33, 64, 100, 256, 257, 513, 768};
  int idx = 0;
  for (int k : ks) {
    for (int m : ms) {
      for (int n : ns) {
        ++idx;
        if (std::size_t(m) * n * k > 4000000) continue;  // the grid's few largest: covered elsewhere
        LinearCase c;
        c.m = m;
        c.n = n;
        c.k = k;
        c.lda = idx % 3 == 0 ? k + 5 : 0;
        c.ldc = idx % 4 == 1 ? n + 3 : 0;
        c.alpha = idx % 5 == 2 ? -0.75f : 1.0f;
        c.accumulate = idx % 2 == 1;
        c.bias = idx % 7 != 3;
        c.seed = uint32_t(idx);
        const LinearData d = make_linear(c);
        const Packed p = pack(f, d);
        ASSERT_EQ(p.w.family, f) << "pack_linear fell back to the reference: the family has no fp32 table";
        const std::vector<float> got = run_linear(p.w, d, 0, m);
        std::vector<double> exact, scale;
        naive_linear(d, 0, m, &exact, &scale);
        ASSERT_TRUE(check_linear(d, got, 0, m, exact, scale)) << family_label(f);
        // Against the reference family (both round: twice the bound).
        const Packed r = pack(Family::kReference, d);
        const std::vector<float> want = run_linear(r.w, d, 0, m);
        std::vector<double> ref_exact(std::size_t(m) * n);
        for (int rr = 0; rr < m; ++rr)
          for (int j = 0; j < n; ++j) ref_exact[std::size_t(rr) * n + j] = want[std::size_t(rr) * d.ldc + j];
        ASSERT_TRUE(check_linear(d, got, 0, m, ref_exact, scale, 2 * kTol)) << family_label(f) << " vs reference";
      }
    }
  }
}

// One-signed data: the bound is the plain relative error of every element, up to K = 3072.
TEST_P(LinearF32, PositiveDataRelativeError) {
  const Family f = GetParam();
  struct S {
    int m, n, k;
  };
  for (const S s : {S{17, 33, 3072}, S{64, 100, 2048}, S{5, 257, 1000}, S{31, 48, 3071}}) {
    LinearCase c;
    c.m = s.m;
    c.n = s.n;
    c.k = s.k;
    c.positive = true;
    c.accumulate = s.m % 2 == 1;
    c.alpha = 0.5f;
    c.seed = uint32_t(s.k);
    const LinearData d = make_linear(c);
    const Packed p = pack(f, d);
    const std::vector<float> got = run_linear(p.w, d, 0, c.m);
    std::vector<double> exact, scale;
    naive_linear(d, 0, c.m, &exact, &scale);
    for (std::size_t i = 0; i < exact.size(); ++i) ASSERT_NEAR(scale[i], std::fabs(exact[i]), 1e-9 * scale[i]);
    const ::testing::AssertionResult r = check_linear(d, got, 0, c.m, exact, scale);
    ASSERT_TRUE(r) << family_label(f);
    std::printf("[ %s ] positive %dx%dx%d: %s\n", family_label(f).c_str(), s.m, s.k, s.n, r.message());
  }
}

// The model's shapes (ViT-B encoder, 512x8 decoder, 320 tokens): every element against the
// reference family, a sample of rows against the double naive.
TEST_P(LinearF32, ModelShapes) {
  const Family f = GetParam();
  struct S {
    int m, k, n;
  };
  const S shapes[] = {{320, 768, 2304}, {320, 768, 768}, {320, 768, 3072}, {320, 3072, 768},
                      {320, 512, 1536}, {320, 512, 512}, {320, 512, 2048}, {320, 2048, 512}};
  uint32_t seed = 100;
  for (const S s : shapes) {
    LinearCase c;
    c.m = s.m;
    c.n = s.n;
    c.k = s.k;
    c.accumulate = s.n == 768 || s.n == 512;  // the residual adds (attention proj, fc2)
    c.seed = ++seed;
    const LinearData d = make_linear(c);
    const Packed p = pack(f, d);
    const Packed r = pack(Family::kReference, d);
    const std::vector<float> got = run_linear(p.w, d, 0, c.m);
    const std::vector<float> want = run_linear(r.w, d, 0, c.m);
    // Every element against the reference, with the scales computed by the reference family on the
    // absolute values (a float approximation of S is all the bound needs).
    const std::vector<float> scale = abs_scale(d);
    std::vector<double> ref_exact(std::size_t(c.m) * c.n), scale_d(std::size_t(c.m) * c.n);
    for (int row = 0; row < c.m; ++row)
      for (int j = 0; j < c.n; ++j) {
        ref_exact[std::size_t(row) * c.n + j] = want[std::size_t(row) * d.ldc + j];
        scale_d[std::size_t(row) * c.n + j] = scale[std::size_t(row) * d.ldc + j];
      }
    const ::testing::AssertionResult vs_ref = check_linear(d, got, 0, c.m, ref_exact, scale_d, 2 * kTol);
    ASSERT_TRUE(vs_ref) << family_label(f) << " vs reference";
    std::printf("[ %s ] %dx%dx%d vs reference: %s\n", family_label(f).c_str(), s.m, s.k, s.n, vs_ref.message());
    for (int row : {0, 1, 13, 14, 15, 159, 160, 167, 168, 201, 319}) {
      std::vector<double> exact, sc;
      naive_linear(d, row, row + 1, &exact, &sc);
      for (int j = 0; j < c.n; ++j) {
        const std::size_t o = std::size_t(row) * d.ldc + j;
        ASSERT_LE(std::fabs(got[o] - exact[j]), kTol * sc[j])
            << family_label(f) << " row " << row << " col " << j << " " << describe(c);
      }
    }
  }
}

// Any split of the rows gives identical bits; rows outside a range and padding are untouched.
TEST_P(LinearF32, RowRangesBitIdentical) {
  const Family f = GetParam();
  for (const LinearCase base : {LinearCase{100, 257, 513, 520, 260, 1.0f, true, true, false, 7},
                                LinearCase{320, 768, 768, 0, 0, 1.0f, false, true, false, 8},
                                LinearCase{45, 33, 3072, 3072, 40, -2.0f, true, false, false, 9}}) {
    const LinearData d = make_linear(base);
    const Packed p = pack(f, d);
    const std::vector<float> whole = run_linear(p.w, d, 0, base.m);
    // Ranges of fixed sizes.
    for (int step : {1, 2, 5, 13, 14, 64, 99}) {
      std::vector<float> out = d.c0;
      for (int b = 0; b < base.m; b += step) out = run_linear(p.w, d, b, std::min(base.m, b + step), out);
      ASSERT_TRUE(same_bits(out, whole)) << family_label(f) << " step " << step << " " << describe(base);
    }
    // A partial range leaves every other row untouched.
    const int b = base.m / 3, e = base.m / 3 + base.m / 4 + 1;
    const std::vector<float> part = run_linear(p.w, d, b, e);
    std::vector<double> exact, scale;
    naive_linear(d, b, e, &exact, &scale);
    ASSERT_TRUE(check_linear(d, part, b, e, exact, scale)) << family_label(f);
    for (int r = b; r < e; ++r)
      ASSERT_EQ(0, std::memcmp(&part[std::size_t(r) * d.ldc], &whole[std::size_t(r) * d.ldc], d.ldc * sizeof(float)));
    // Two threads at once on disjoint ranges of one output.
    std::vector<float> out = d.c0;
    Aligned s0(dk::linear_scratch_bytes(p.w, base.m)), s1(dk::linear_scratch_bytes(p.w, base.m));
    const int mid = base.m * 3 / 7;
    std::thread t0([&] {
      dk::linear_run(p.w, d.a.data(), d.lda, out.data(), d.ldc, base.alpha, base.accumulate, 0, mid, s0.get());
    });
    std::thread t1([&] {
      dk::linear_run(p.w, d.a.data(), d.lda, out.data(), d.ldc, base.alpha, base.accumulate, mid, base.m, s1.get());
    });
    t0.join();
    t1.join();
    ASSERT_TRUE(same_bits(out, whole)) << family_label(f) << " two threads " << describe(base);
  }
}

// Degenerate sizes: k = 0 (bias only), empty row ranges.
TEST_P(LinearF32, Degenerate) {
  const Family f = GetParam();
  LinearCase c;
  c.m = 5;
  c.n = 37;
  c.k = 0;
  c.accumulate = true;
  c.alpha = 2.0f;
  const LinearData d = make_linear(c);
  const Packed p = pack(f, d);
  const std::vector<float> got = run_linear(p.w, d, 0, c.m);
  std::vector<double> exact, scale;
  naive_linear(d, 0, c.m, &exact, &scale);
  ASSERT_TRUE(check_linear(d, got, 0, c.m, exact, scale));
  LinearCase c2;
  c2.m = 9;
  c2.n = 40;
  c2.k = 70;
  const LinearData d2 = make_linear(c2);
  const Packed p2 = pack(f, d2);
  ASSERT_TRUE(same_bits(run_linear(p2.w, d2, 4, 4), d2.c0));
}

// view_packed_linear on pack_linear's bytes computes the same bits.
TEST_P(LinearF32, ViewOfPackedBytes) {
  const Family f = GetParam();
  LinearCase c;
  c.m = 19;
  c.n = 70;
  c.k = 300;
  const LinearData d = make_linear(c);
  const Packed p = pack(f, d);
  dk::PackedLinear v;
  ASSERT_TRUE(dk::view_packed_linear(f, WeightType::kF32, p.w.weights, d.bias.data(), c.n, c.k, &v))
      << family_label(f) << " cannot view its own fp32 layout";
  EXPECT_EQ(v.run, p.w.run) << family_label(f) << ": the view resolves another kernel than the pack";
  EXPECT_TRUE(same_bits(run_linear(v, d, 0, c.m), run_linear(p.w, d, 0, c.m)));
}

INSTANTIATE_TEST_SUITE_P(Families, LinearF32, ::testing::ValuesIn(families_in_this_build()), param_name);

#if defined(__x86_64__)
// x86_avx2, x86_vnni and x86_vnni's AVX2 path (CPUs with AVX-VNNI, without AVX-512) agree bit for bit.
TEST(LinearF32X86, FamiliesAndFallbackAgreeBitForBit) {
  if (!dk::family_runs_here(Family::kX86Avx2) || !dk::family_runs_here(Family::kX86Vnni))
    GTEST_SKIP() << "needs x86_avx2 and x86_vnni";
  for (const LinearCase c : {LinearCase{37, 100, 513, 600, 101, 0.5f, true, true, false, 21},
                             LinearCase{160, 768, 768, 0, 0, 1.0f, false, true, false, 22},
                             LinearCase{7, 33, 3072, 0, 0, 1.0f, true, false, false, 23}}) {
    const LinearData d = make_linear(c);
    const Packed avx2 = pack(Family::kX86Avx2, d);
    const Packed vnni = pack(Family::kX86Vnni, d);
    const std::vector<float> x = run_linear(avx2.w, d, 0, c.m);
    const std::vector<float> y = run_linear(vnni.w, d, 0, c.m);
    EXPECT_TRUE(same_bits(x, y)) << describe(c);
    // The AVX2 driver over x86_vnni's 32-wide panels (what a CPU without AVX-512 runs).
    std::vector<float> z = d.c0;
    dk::detail::x86_avx2_f32_gemm(static_cast<const float*>(vnni.w.weights), 32, c.n, c.k, vnni.w.bias, d.a.data(),
                                  d.lda, z.data(), d.ldc, c.alpha, c.accumulate, 0, c.m);
    EXPECT_TRUE(same_bits(z, y)) << "AVX2 path of x86_vnni, " << describe(c);
  }
}
#endif

// ---- convolutions ----------------------------------------------------------------------------------
struct ConvCase {
  int in_h, in_w, in_c, out_c, kernel, stride, pad;
  bool bias, residual;
  uint32_t seed;
};

std::string describe(const ConvCase& c) {
  char b[200];
  std::snprintf(b, sizeof b, "in %dx%dx%d out_c %d k%d s%d p%d bias %d residual %d", c.in_h, c.in_w, c.in_c, c.out_c,
                c.kernel, c.stride, c.pad, int(c.bias), int(c.residual));
  return b;
}

struct ConvData {
  ConvCase c;
  int out_h, out_w;
  std::vector<float> in, wf, bias, residual;  // wf: fp32 weights (OHWI); for fp16, the widened halves
  std::vector<uint16_t> wh;                   // fp16 weights (OHWI)
};

ConvData make_conv(const ConvCase& c, WeightType t) {
  ConvData d;
  d.c = c;
  d.out_h = dk::ref::conv2d_out_size(c.in_h, c.kernel, c.stride, c.pad);
  d.out_w = dk::ref::conv2d_out_size(c.in_w, c.kernel, c.stride, c.pad);
  std::mt19937 rng(c.seed);
  d.in = random_vec(std::size_t(c.in_h) * c.in_w * c.in_c, rng);
  d.wf = random_vec(std::size_t(c.out_c) * c.kernel * c.kernel * c.in_c, rng);
  if (t == WeightType::kF16) {
    d.wh.resize(d.wf.size());
    for (std::size_t i = 0; i < d.wf.size(); ++i) {
      d.wh[i] = dk::detail::float_to_half(d.wf[i]);
      d.wf[i] = dk::detail::half_to_float(d.wh[i]);
    }
  }
  if (c.bias) d.bias = random_vec(c.out_c, rng);
  if (c.residual) d.residual = random_vec(std::size_t(d.out_h) * d.out_w * c.out_c, rng);
  return d;
}

void naive_conv(const ConvData& d, std::vector<double>* exact, std::vector<double>* scale) {
  const ConvCase& c = d.c;
  exact->assign(std::size_t(d.out_h) * d.out_w * c.out_c, 0.0);
  scale->assign(exact->size(), 0.0);
  for (int oy = 0; oy < d.out_h; ++oy)
    for (int ox = 0; ox < d.out_w; ++ox)
      for (int co = 0; co < c.out_c; ++co) {
        double s = c.bias ? d.bias[co] : 0.0, sa = std::fabs(s);
        for (int ky = 0; ky < c.kernel; ++ky) {
          const int iy = oy * c.stride + ky - c.pad;
          if (iy < 0 || iy >= c.in_h) continue;
          for (int kx = 0; kx < c.kernel; ++kx) {
            const int ix = ox * c.stride + kx - c.pad;
            if (ix < 0 || ix >= c.in_w) continue;
            const float* x = d.in.data() + (std::size_t(iy) * c.in_w + ix) * c.in_c;
            const float* w = d.wf.data() + ((std::size_t(co) * c.kernel + ky) * c.kernel + kx) * c.in_c;
            for (int ci = 0; ci < c.in_c; ++ci) {
              const double p = double(x[ci]) * w[ci];
              s += p;
              sa += std::fabs(p);
            }
          }
        }
        const std::size_t o = (std::size_t(oy) * d.out_w + ox) * c.out_c + co;
        if (c.residual) {
          s += d.residual[o];
          sa += std::fabs(d.residual[o]);
        }
        (*exact)[o] = s;
        (*scale)[o] = sa;
      }
}

struct PackedC {
  std::unique_ptr<Aligned> mem;
  dk::PackedConv w;
};

PackedC pack_conv(Family f, WeightType t, const ConvData& d) {
  PackedC p;
  const ConvCase& c = d.c;
  const std::size_t bytes = dk::packed_conv_bytes(f, t, c.out_c, c.kernel, c.in_c);
  p.mem = std::make_unique<Aligned>(bytes);
  const void* w = t == WeightType::kF16 ? static_cast<const void*>(d.wh.data()) : d.wf.data();
  dk::pack_conv(f, t, w, nullptr, c.bias ? d.bias.data() : nullptr, c.out_c, c.kernel, c.in_c, p.mem->get(), &p.w);
  EXPECT_TRUE(p.mem->guard_intact()) << family_label(f) << ": pack_conv wrote past packed_conv_bytes";
  return p;
}

// Output rows [b, e) into `out` (sentinel-filled when empty).
std::vector<float> run_conv(const dk::PackedConv& w, const ConvData& d, int b, int e, std::vector<float> out = {}) {
  if (out.empty()) out.assign(std::size_t(d.out_h) * d.out_w * d.c.out_c, sentinel());
  dk::ConvIo io;
  io.in = d.in.data();
  io.in_h = d.c.in_h;
  io.in_w = d.c.in_w;
  io.out = out.data();
  io.out_h = d.out_h;
  io.out_w = d.out_w;
  io.stride = d.c.stride;
  io.pad = d.c.pad;
  io.residual = d.c.residual ? d.residual.data() : nullptr;
  Aligned scratch(dk::conv_scratch_bytes(w, d.c.in_w));
  dk::conv2d_run(w, io, b, e, scratch.get());
  EXPECT_TRUE(scratch.guard_intact()) << "conv2d_run wrote past conv_scratch_bytes";
  return out;
}

::testing::AssertionResult check_conv(const ConvData& d, const std::vector<float>& got, int b, int e,
                                      const std::vector<double>& exact, const std::vector<double>& scale,
                                      double tol = kTol) {
  const std::size_t row = std::size_t(d.out_w) * d.c.out_c;
  int bad = 0;
  std::string msg;
  for (std::size_t o = 0; o < got.size(); ++o) {
    const int oy = int(o / row);
    if (oy < b || oy >= e) {
      if (!is_sentinel(got[o]) && bad++ < 5) msg += "\n  touched outside the range at " + std::to_string(o);
      continue;
    }
    const double err = std::fabs(double(got[o]) - exact[o]);
    if (!(err <= tol * scale[o]) && bad++ < 5) {
      msg += "\n  [" + std::to_string(o) + "] (oy " + std::to_string(oy) + " ox " +
             std::to_string((o % row) / d.c.out_c) + " co " + std::to_string(o % d.c.out_c) + ") got " +
             std::to_string(got[o]) + " want " + std::to_string(exact[o]);
    }
  }
  if (bad) return ::testing::AssertionFailure() << bad << " bad (" << describe(d.c) << ")" << msg;
  return ::testing::AssertionSuccess();
}

struct ConvParam {
  Family family;
  WeightType type;
};

class Conv : public ::testing::TestWithParam<ConvParam> {
 protected:
  void SetUp() override {
    if (!dk::family_runs_here(GetParam().family))
      GTEST_SKIP() << family_label(GetParam().family) << " does not run here (CPU or build lacks it)";
  }
  void check_case(const ConvCase& c, bool splits) {
    const Family f = GetParam().family;
    const WeightType t = GetParam().type;
    const ConvData d = make_conv(c, t);
    const PackedC p = pack_conv(f, t, d);
    ASSERT_EQ(p.w.family, f) << "pack_conv fell back to the reference: the family has no conv table";
    const std::vector<float> got = run_conv(p.w, d, 0, d.out_h);
    std::vector<double> exact, scale;
    naive_conv(d, &exact, &scale);
    ASSERT_TRUE(check_conv(d, got, 0, d.out_h, exact, scale)) << family_label(f);
    // Against the reference family of the same weight type.
    const PackedC r = pack_conv(Family::kReference, t, d);
    const std::vector<float> want = run_conv(r.w, d, 0, d.out_h);
    std::vector<double> want_d(want.begin(), want.end());
    ASSERT_TRUE(check_conv(d, got, 0, d.out_h, want_d, scale, 2 * kTol)) << family_label(f) << " vs reference";
    if (!splits) return;
    // Row ranges: single rows, then a partial range leaving the rest untouched.
    std::vector<float> rows;
    for (int oy = 0; oy < d.out_h; ++oy) rows = run_conv(p.w, d, oy, oy + 1, rows);
    ASSERT_TRUE(same_bits(rows, got)) << family_label(f) << " row by row, " << describe(c);
    const int b = d.out_h / 3, e = std::min(d.out_h, b + 2);
    const std::vector<float> part = run_conv(p.w, d, b, e);
    ASSERT_TRUE(check_conv(d, part, b, e, exact, scale)) << family_label(f) << " rows " << b << ".." << e;
  }
};

std::string conv_param_name(const ::testing::TestParamInfo<ConvParam>& info) {
  return std::string(dk::family_name(info.param.family)) + (info.param.type == WeightType::kF16 ? "_f16" : "_f32");
}

TEST_P(Conv, ShapeGrid) {
  struct Sp {
    int h, w;
  };
  const Sp spatial[] = {{1, 1}, {2, 3}, {5, 7}, {9, 4}, {16, 16}, {17, 13}};
  const int cins[] = {1, 3, 8, 16, 17, 33, 64};
  const int couts[] = {1, 5, 16, 17, 31, 32, 33, 48, 64};
  uint32_t seed = 1;
  for (const Sp sp : spatial)
    for (int cin : cins)
      for (int cout : couts) {
        ++seed;
        const int variant = int(seed % 4);
        // kernel 3 pad 1 stride 1 / stride 2, kernel 1 pad 0, kernel 3 pad 0 (valid).
        ConvCase c{sp.h, sp.w, cin, cout, 3, 1, 1, seed % 3 != 0, seed % 2 == 0, seed};
        if (variant == 1) c.stride = 2;
        if (variant == 2) {
          c.kernel = 1;
          c.pad = 0;
        }
        if (variant == 3 && sp.h >= 3 && sp.w >= 3) c.pad = 0;
        check_case(c, seed % 5 == 0);
        if (HasFatalFailure()) return;
      }
}

// Both strides and a residual on every spatial tail, a few channel tails each.
TEST_P(Conv, StridesAndResidual) {
  uint32_t seed = 500;
  for (int stride : {1, 2})
    for (int h : {1, 2, 3, 4, 7, 10})
      for (int w : {1, 2, 3, 5, 8, 11, 20}) {
        ConvCase c{h, w, 19, 37, 3, stride, 1, true, true, ++seed};
        check_case(c, true);
        if (HasFatalFailure()) return;
      }
}

// The DPT head's layer shapes (ViT-B hooks, 256 features), on smaller maps than the model's to keep
// the double naive quick: 3x3 256 -> 256, the stride-2 down-projection 768 -> 768, the output head
// 256 -> 128 and 128 -> 32.
TEST_P(Conv, DptShapes) {
  const ConvCase cases[] = {
      {16, 20, 256, 256, 3, 1, 1, false, true, 901}, {10, 8, 256, 256, 3, 1, 1, true, false, 902},
      {12, 10, 768, 768, 3, 2, 1, true, false, 903}, {24, 20, 256, 128, 3, 1, 1, true, false, 904},
      {48, 40, 128, 32, 3, 1, 1, true, false, 905}};
  for (const ConvCase& c : cases) {
    check_case(c, false);
    if (HasFatalFailure()) return;
  }
}

std::vector<ConvParam> conv_params() {
  std::vector<ConvParam> v;
  for (Family f : families_in_this_build())
    for (WeightType t : {WeightType::kF32, WeightType::kF16}) v.push_back({f, t});
  return v;
}

INSTANTIATE_TEST_SUITE_P(Families, Conv, ::testing::ValuesIn(conv_params()), conv_param_name);

#if defined(__x86_64__)
// The AVX2 and AVX-512 convolutions run the same chain per output element: identical bits.
TEST(ConvX86, FamiliesAgreeBitForBit) {
  if (!dk::family_runs_here(Family::kX86Avx2) || !dk::family_runs_here(Family::kX86Vnni))
    GTEST_SKIP() << "needs x86_avx2 and x86_vnni";
  for (WeightType t : {WeightType::kF32, WeightType::kF16}) {
    for (const ConvCase c : {ConvCase{9, 13, 37, 45, 3, 1, 1, true, true, 77}, ConvCase{16, 20, 64, 64, 3, 2, 1, true, false, 78},
                             ConvCase{5, 6, 33, 20, 1, 1, 0, false, false, 79}}) {
      const ConvData d = make_conv(c, t);
      const PackedC a = pack_conv(Family::kX86Avx2, t, d);
      const PackedC b = pack_conv(Family::kX86Vnni, t, d);
      EXPECT_TRUE(same_bits(run_conv(a.w, d, 0, d.out_h), run_conv(b.w, d, 0, d.out_h))) << describe(c);
    }
  }
}
#endif

}  // namespace
