// The int8 section of dvo_gemm_bench: our int8 Linear families against XNNPACK's qs8
// fully-connected operator (Debian 2022 build) on the ViT-B / decoder shapes, on one shared
// pthreadpool, interleaved, plus the machine's measured vpdpbusd peak (bench/peak_probe.h).
//
// Hook (called from bench/gemm_bench.cc's main, after the fp32 section):
//   namespace dvo_bench {
//   int run_gemm_bench_s8(pthreadpool_t pool, int threads, int reps, int warmup, int chunk,
//                         const std::string& shapes, double peak_seconds, std::string* json);
//   }
// shapes: "vit", "decoder", "all" or "MxKxN,..." (as --shapes); peak_seconds: length of each
// peak probe (0 skips it); json: when not null, receives a JSON object for the section.
// Returns 0, or 1 when a kernel's output differs from the reference family's.
//
// What is timed, per shape (M rows, K inputs, N outputs; 2*M*K*N operations):
//   xnnpack_qs8      xnn_run_operator of a qs8 fully-connected (int8 in, int8 out, per-tensor
//                    scales; activations already int8: its time excludes any quantisation)
//   <family>         linear_run of our kS8 layer (fp32 in, fp32 out: dynamic per-row activation
//                    quantisation, exact int32 dot products, per-channel dequantisation + bias),
//                    rows split in one contiguous range per pool thread as the runtime does
//                    (chunk > 0: linear_run called chunk rows at a time, the runtime's kRowBlock
//                    is 64)
//   x86_vnni/avxvnni the same x86_vnni layer forced onto its AVX-VNNI (ymm) path
// Every implementation runs once per repetition in an order rotated by one each repetition;
// "x xnnpack (paired median)" is the median over repetitions of t_xnnpack / t_ours of the same
// repetition; "best/best" the ratio of the fastest repetitions (on a shared, loaded machine the
// median is dominated by time slices lost to other processes, the best by what the code can do);
// "% peak" the best GOP/s over the measured vpdpbusd peak (best of short probes, same threads). Our outputs are checked
// bit for bit against the reference family before timing.
//
// Standalone: compile with -DDVO_GEMM_BENCH_S8_MAIN for a main() of its own
//   dvo_gemm_bench_s8 [--threads 2] [--reps 30] [--warmup 5] [--chunk 0] [--shapes all] [--peak 1]
#include <pthreadpool.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "dvo/kernels/cpu.h"
#include "dvo/kernels/linear.h"
#include "peak_probe.h"

#if DVO_BENCH_HAVE_XNNPACK
#include <xnnpack.h>
#endif

namespace dvo::kernels::detail {
#if defined(__x86_64__)
void x86_vnni_s8_force_path(int path);  // kernels/x86/vnni_s8.cc: 0 auto, 1 zmm, 2 ymm
#endif
}  // namespace dvo::kernels::detail

namespace dvo_bench {

int run_gemm_bench_s8(pthreadpool_t pool, int threads, int reps, int warmup, int chunk, const std::string& shapes,
                      double peak_seconds, std::string* json);

namespace {

using dvo::kernels::Family;
using dvo::kernels::PackedLinear;
using dvo::kernels::WeightType;

struct Shape {
  int m, k, n;
  const char* tag;
};

double now_s() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

struct Free {
  void operator()(void* p) const { std::free(p); }
};
using Buffer = std::unique_ptr<uint8_t, Free>;
Buffer alloc64(std::size_t bytes) {
  return Buffer(static_cast<uint8_t*>(std::aligned_alloc(64, std::max<std::size_t>(64, (bytes + 63) / 64 * 64))));
}

std::vector<Shape> parse_shapes(const std::string& spec) {
  std::vector<Shape> out;
  std::size_t b = 0;
  while (b <= spec.size()) {
    std::size_t e = spec.find(',', b);
    if (e == std::string::npos) e = spec.size();
    const std::string s = spec.substr(b, e - b);
    if (s == "all" || s == "vit")
      for (Shape x : {Shape{320, 768, 2304, "vit"}, Shape{320, 768, 768, "vit"}, Shape{320, 768, 3072, "vit"},
                      Shape{320, 3072, 768, "vit"}})
        out.push_back(x);
    if (s == "all" || s == "decoder")
      for (Shape x : {Shape{320, 512, 1536, "decoder"}, Shape{320, 512, 512, "decoder"},
                      Shape{320, 512, 2048, "decoder"}, Shape{320, 2048, 512, "decoder"},
                      Shape{320, 768, 512, "decoder"}})
        out.push_back(x);
    if (s != "all" && s != "vit" && s != "decoder" && !s.empty()) {
      Shape x{0, 0, 0, "custom"};
      if (std::sscanf(s.c_str(), "%dx%dx%d", &x.m, &x.k, &x.n) == 3 && x.m > 0 && x.k > 0 && x.n > 0)
        out.push_back(x);
      else
        std::fprintf(stderr, "gemm_bench_s8: bad shape %s (skipped)\n", s.c_str());
    }
    b = e + 1;
  }
  return out;
}

struct Impl {
  std::string name;
  std::function<void()> run;
  const float* out = nullptr;  // null for XNNPACK (int8 output, not compared)
  std::vector<double> seconds, ratio;
};

struct Task {
  const PackedLinear* w;
  const float* a;
  float* c;
  int m, k, n, threads, chunk;
  std::vector<Buffer>* scratch;
  int path;  // x86_vnni: 0 auto, 2 AVX-VNNI
};

void task_fn(void* ctx, size_t t) {
  const Task& task = *static_cast<const Task*>(ctx);
  const int b = int(std::size_t(task.m) * t / task.threads);
  const int e = int(std::size_t(task.m) * (t + 1) / task.threads);
  const int step = task.chunk > 0 ? task.chunk : std::max(1, e - b);
  for (int r = b; r < e; r += step)
    dvo::kernels::linear_run(*task.w, task.a, task.k, task.c, task.n, 1.0f, false, r, std::min(e, r + step),
                             (*task.scratch)[t].get());
}

void set_path(int path) {
#if defined(__x86_64__)
  dvo::kernels::detail::x86_vnni_s8_force_path(path);
#else
  (void)path;
#endif
}

}  // namespace

int run_gemm_bench_s8(pthreadpool_t pool, int threads, int reps, int warmup, int chunk, const std::string& shapes,
                      double peak_seconds, std::string* json) {
  const auto& cpu = dvo::kernels::cpu_features();
  // The peak: the best of many short probes (on a shared machine a long probe averages in the
  // time other processes take; the best short burst is what the core can do).
  PeakResult peak;
  if (peak_seconds > 0) {
    const int bursts = std::max(1, int(peak_seconds / 0.02));
    for (int i = 0; i < bursts; ++i) {
      const PeakResult p = measure_peak(threads, 0.02, {});
      if (p.int8_gops > peak.int8_gops) {
        const double fp32 = std::max(peak.fp32_gflops, p.fp32_gflops);
        peak = p;
        peak.fp32_gflops = fp32;
      }
      peak.fp32_gflops = std::max(peak.fp32_gflops, p.fp32_gflops);
    }
  }
  std::printf("\n[int8] %d threads, %d reps + %d warmup, interleaved, chunk %d rows; measured vpdpbusd peak "
              "(%s, %d threads): %.0f GOP/s; fp32 FMA peak (%s): %.0f GFLOP/s\n",
              threads, reps, warmup, chunk, peak.int8_isa.c_str(), threads, peak.int8_gops, peak.fp32_isa.c_str(),
              peak.fp32_gflops);
  std::printf("| M x K x N | impl | median ms | best ms | GOP/s (best) | x xnnpack_qs8 (paired median) | "
              "x xnnpack_qs8 (best/best) | %% VNNI peak (best) | bits = reference |\n"
              "|---|---|---:|---:|---:|---:|---:|---:|---|\n");
  std::string js = "{\"threads\": " + std::to_string(threads) + ", \"chunk\": " + std::to_string(chunk) +
                   ", \"vnni_peak_gops\": " + std::to_string(peak.int8_gops) + ", \"rows\": [";
  bool first_row = true;
  int status = 0;

  struct Fam {
    std::string name;
    Family f;
    int path;
  };
  // Every family with int8 kernels of its own that runs here (the family table, dispatch.cc).
  std::vector<Fam> fams;
  for (Family f : dvo::kernels::kAllFamilies)
    if (f != Family::kReference && dvo::kernels::family_runs_here(f) &&
        dvo::kernels::family_has_linear(f, dvo::kernels::WeightType::kS8))
      fams.push_back({dvo::kernels::family_name(f), f, 0});
#if defined(__x86_64__)
  // x86_vnni's second path: AVX-VNNI on ymm, what it runs on CPUs without AVX-512.
  const bool zmm = cpu.avx512f && cpu.avx512bw && cpu.avx512vl && cpu.avx512vnni;
  for (Fam& fam : fams)
    if (fam.f == Family::kX86Vnni && !zmm) fam.name = "x86_vnni/avxvnni";
  if (zmm && cpu.avxvnni) fams.push_back({"x86_vnni/avxvnni", Family::kX86Vnni, 2});
#endif

  for (const Shape& s : parse_shapes(shapes)) {
    const std::size_t mk = std::size_t(s.m) * s.k, nk = std::size_t(s.n) * s.k, mn = std::size_t(s.m) * s.n;
    std::mt19937 rng(1);
    std::normal_distribution<float> nd(0.0f, 1.0f);
    std::uniform_int_distribution<int> qd(-127, 127);
    std::vector<float> a(mk), bias(s.n), scales(s.n);
    std::vector<int8_t> q(nk), a8(mk);
    for (auto& x : a) x = nd(rng);
    for (auto& x : q) x = static_cast<int8_t>(qd(rng));
    for (auto& x : bias) x = 0.1f * nd(rng);
    for (auto& x : scales) x = 0.01f * std::exp(0.3f * nd(rng));
    for (std::size_t i = 0; i < mk; ++i) a8[i] = static_cast<int8_t>(std::max(-127.0f, std::min(127.0f, std::nearbyint(a[i] * 32.0f))));

    std::vector<Impl> impls;
    std::vector<std::vector<float>> outs;
    outs.reserve(fams.size() + 2);
#if DVO_BENCH_HAVE_XNNPACK
    std::vector<int32_t> b32(s.n);
    for (int j = 0; j < s.n; ++j) b32[j] = int32_t(std::lround(bias[j] / (scales[j] / 32.0f)));
    std::vector<int8_t> out8(mn);
    xnn_operator_t op = nullptr;
    const float out_scale = std::sqrt(float(s.k)) * 127.0f / 32.0f / 8.0f;
    if (xnn_create_fully_connected_nc_qs8(s.k, s.n, s.k, s.n, 0, 1.0f / 32.0f, 1.0f / 127.0f, q.data(), b32.data(), 0,
                                          out_scale, -128, 127, 0, &op) != xnn_status_success ||
        xnn_setup_fully_connected_nc_qs8(op, s.m, a8.data(), out8.data(), pool) != xnn_status_success) {
      std::fprintf(stderr, "gemm_bench_s8: XNNPACK qs8 fully-connected setup failed for %dx%dx%d\n", s.m, s.k, s.n);
      return 1;
    }
    impls.push_back({"xnnpack_qs8", [op, pool] { xnn_run_operator(op, pool); }, nullptr, {}, {}});
#endif

    // The reference family's result: what every family must reproduce bit for bit.
    std::vector<float> want(mn, 0.0f);
    {
      Buffer packed = alloc64(dvo::kernels::packed_linear_bytes(Family::kReference, WeightType::kS8, s.n, s.k));
      PackedLinear w;
      dvo::kernels::pack_linear(Family::kReference, WeightType::kS8, q.data(), scales.data(), bias.data(), s.n, s.k,
                                packed.get(), &w);
      Buffer scr = alloc64(dvo::kernels::linear_scratch_bytes(w, s.m));
      dvo::kernels::linear_run(w, a.data(), s.k, want.data(), s.n, 1.0f, false, 0, s.m, scr.get());
    }

    std::vector<Buffer> packed;
    std::vector<PackedLinear> pl(fams.size());
    std::vector<std::vector<Buffer>> scratch(fams.size());
    std::vector<Task> tasks(fams.size());
    for (std::size_t f = 0; f < fams.size(); ++f) {
      packed.push_back(alloc64(dvo::kernels::packed_linear_bytes(fams[f].f, WeightType::kS8, s.n, s.k)));
      dvo::kernels::pack_linear(fams[f].f, WeightType::kS8, q.data(), scales.data(), bias.data(), s.n, s.k,
                                packed.back().get(), &pl[f]);
      const int rows_per_call = chunk > 0 ? chunk : (s.m + threads - 1) / threads;
      const std::size_t sb = dvo::kernels::linear_scratch_bytes(pl[f], rows_per_call);
      for (int t = 0; t < threads; ++t) scratch[f].push_back(alloc64(sb));
      outs.emplace_back(mn, 0.0f);
      tasks[f] = Task{&pl[f], a.data(), outs.back().data(), s.m, s.k, s.n, threads, chunk, &scratch[f], fams[f].path};
      Task* task = &tasks[f];
      impls.push_back({fams[f].name,
                       [task, pool, threads] {
                         set_path(task->path);
                         pthreadpool_parallelize_1d(pool, task_fn, task, threads, 0);
                         set_path(0);
                       },
                       outs.back().data(), {}, {}});
    }

    std::vector<bool> exact(impls.size(), true);
    for (std::size_t i = 0; i < impls.size(); ++i) {
      impls[i].run();
      if (impls[i].out) exact[i] = std::memcmp(impls[i].out, want.data(), mn * sizeof(float)) == 0;
      if (!exact[i]) status = 1;
    }
    for (int rep = 0; rep < warmup + reps; ++rep) {
      std::vector<double> t(impls.size());
      for (std::size_t j = 0; j < impls.size(); ++j) {
        const std::size_t i = (j + rep) % impls.size();
        const double t0 = now_s();
        impls[i].run();
        t[i] = now_s() - t0;
      }
      if (rep < warmup) continue;
      for (std::size_t i = 0; i < impls.size(); ++i) {
        impls[i].seconds.push_back(t[i]);
        impls[i].ratio.push_back(t[0] / t[i]);
      }
    }
    const double ops = 2.0 * s.m * s.k * s.n;
    for (std::size_t i = 0; i < impls.size(); ++i) {
      const double med = median(impls[i].seconds);
      const double best = *std::min_element(impls[i].seconds.begin(), impls[i].seconds.end());
      const double gops = ops / best / 1e9;
#if DVO_BENCH_HAVE_XNNPACK
      const double ratio = median(impls[i].ratio);
      const double ratio_best = *std::min_element(impls[0].seconds.begin(), impls[0].seconds.end()) / best;
#else
      const double ratio = 0, ratio_best = 0;
#endif
      const double pct = peak.int8_gops > 0 ? 100.0 * gops / peak.int8_gops : 0;
      std::printf("| %dx%dx%d | %s | %.3f | %.3f | %.0f | %.2f | %.2f | %.0f%% | %s |\n", s.m, s.k, s.n,
                  impls[i].name.c_str(), med * 1e3, best * 1e3, gops, ratio, ratio_best, pct,
                  impls[i].out ? (exact[i] ? "yes" : "NO") : "-");
      char buf[640];
      std::snprintf(buf, sizeof(buf),
                    "%s{\"m\": %d, \"k\": %d, \"n\": %d, \"tag\": \"%s\", \"impl\": \"%s\", \"median_ms\": %.4f, "
                    "\"best_ms\": %.4f, \"gops_best\": %.2f, \"ratio_to_xnnpack_qs8\": %.4f, "
                    "\"ratio_best_to_best\": %.4f, \"percent_of_vnni_peak\": %.2f, \"exact\": %s}",
                    first_row ? "" : ", ", s.m, s.k, s.n, s.tag, impls[i].name.c_str(), med * 1e3, best * 1e3, gops,
                    ratio, ratio_best, pct, impls[i].out ? (exact[i] ? "true" : "false") : "null");
      first_row = false;
      js += buf;
    }
    std::fflush(stdout);
#if DVO_BENCH_HAVE_XNNPACK
    xnn_delete_operator(op);
#endif
  }
  js += "]}";
  if (json) *json = js;
  return status;
}

}  // namespace dvo_bench

#ifdef DVO_GEMM_BENCH_S8_MAIN
int main(int argc, char** argv) {
  int threads = 2, reps = 30, warmup = 5, chunk = 0;
  double peak = 1.0;
  std::string shapes = "all", json_path;
  const char* usage =
      "usage: dvo_gemm_bench_s8 [--threads T] [--reps R] [--warmup W] [--chunk ROWS] [--shapes all|MxKxN,...]\n"
      "                         [--peak GOPS] [--json FILE]\n";
  for (int i = 1; i < argc; i += 2) {
    const std::string k = argv[i];
    if (k == "--help" || k == "-h") {
      std::fputs(usage, stdout);
      return 0;
    }
    if (i + 1 >= argc) {
      std::fprintf(stderr, "%s needs a value\n%s", k.c_str(), usage);
      return 2;
    }
    const std::string v = argv[i + 1];
    if (k == "--threads") threads = std::max(1, std::atoi(v.c_str()));
    else if (k == "--reps") reps = std::max(1, std::atoi(v.c_str()));
    else if (k == "--warmup") warmup = std::max(0, std::atoi(v.c_str()));
    else if (k == "--chunk") chunk = std::max(0, std::atoi(v.c_str()));
    else if (k == "--shapes") shapes = v;
    else if (k == "--peak") peak = std::atof(v.c_str());
    else if (k == "--json") json_path = v;
    else {
      std::fprintf(stderr, "unknown argument %s\n%s", k.c_str(), usage);
      return 2;
    }
  }
#if DVO_BENCH_HAVE_XNNPACK
  if (xnn_initialize(nullptr) != xnn_status_success) return 1;
#endif
  pthreadpool_t pool = pthreadpool_create(threads);
  std::string json;
  const int rc = dvo_bench::run_gemm_bench_s8(pool, threads, reps, warmup, chunk, shapes, peak, &json);
  if (!json_path.empty()) {
    if (FILE* f = std::fopen(json_path.c_str(), "w")) {
      std::fputs(json.c_str(), f);
      std::fputc('\n', f);
      std::fclose(f);
    }
  }
  pthreadpool_destroy(pool);
  return rc;
}
#endif
