// dvo_gemm_bench: the kernel families' Linear kernels against XNNPACK's fully-connected operator,
// one shape at a time, in one process, interleaved.
//
//   dvo_gemm_bench [--threads 2] [--reps 40] [--warmup 5] [--shapes vit|decoder|all|MxKxN,...]
//                  [--families x86_avx2,x86_vnni,...] [--chunk 0] [--split static|dynamic]
//                  [--reference] [--json out.json]
//
// Threads: one pthreadpool of --threads threads (the calling thread is one of them) runs
// everything. XNNPACK gets it in xnn_setup_fully_connected_nc_f32 and splits the work its own way
// (2D tiles over rows and columns). Our families get the same pool through
// pthreadpool_parallelize_1d with one item per thread, item t computing the contiguous row range
// [t*M/T, (t+1)*M/T) with linear_run — the way the runtime splits rows. --chunk R feeds each range
// to linear_run R rows at a time (the runtime uses R = 64, runtime/src/weights.h kRowBlock); 0 (the
// default) gives each thread its whole range in one call. --split dynamic runs our families the
// way the runtime's ThreadPool schedules a Linear instead: chunks of ceil(M / 4T) rows taken by
// whichever thread is free (pthreadpool_parallelize_1d_tile_1d; CPU time is then the process's).
//
// Timing: per repetition every implementation runs once, in an order rotated by one each
// repetition; --warmup repetitions are discarded. Reported per shape and implementation: the median
// time and its GFLOP/s (2*M*K*N / time), and the ratio to XNNPACK as the median over repetitions of
// t_xnnpack / t_ours measured in the same repetition (paired, so slow drifts of a shared machine
// cancel). Outputs are checked against XNNPACK's before timing.
//
// Sections: each section registers shapes and implementations of one weight type; "fp32" is below.
// A second section (int8 / fp16 against XNNPACK qs8 / f16) plugs in the same way: a function with
// the signature of run_fp32_section, added to kSections.
#include <pthreadpool.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "dvo/kernels/linear.h"

#if DVO_BENCH_HAVE_XNNPACK
#include <xnnpack.h>
#endif

namespace {

using dvo::kernels::Family;
using dvo::kernels::WeightType;

struct Shape {
  int m, k, n;
  std::string tag;  // "vit" / "decoder" / "custom"
};

struct Options {
  int threads = 2;
  int reps = 40;
  int warmup = 5;
  int chunk = 0;
  bool dynamic_split = false;  // --split dynamic: our families on the runtime's dynamic row chunks
  bool reference = false;
  std::vector<Shape> shapes;
  std::vector<Family> families;
  std::string json;
  std::vector<std::string> sections;  // empty: all
};

// ---- small helpers -------------------------------------------------------------------------------
double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
// CPU seconds of the whole process (every thread, user + system): on a shared, overloaded machine
// the time a thread was descheduled is not counted. Idle spinning of the pool's workers is counted
// (for every implementation alike).
double cpu_s() {
  timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

struct AlignedFree {
  void operator()(void* p) const { std::free(p); }
};
using Buffer = std::unique_ptr<uint8_t, AlignedFree>;
Buffer alloc64(std::size_t bytes) {
  return Buffer(static_cast<uint8_t*>(std::aligned_alloc(64, std::max<std::size_t>(64, (bytes + 63) / 64 * 64))));
}

std::vector<float> random_floats(std::size_t n, uint32_t seed, float scale) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> d(-scale, scale);
  std::vector<float> v(n);
  for (float& x : v) x = d(rng);
  return v;
}

// IEEE half bits of f (round to nearest even; the bench's weights are small normal numbers).
uint16_t half_bits(float f) {
  uint32_t x;
  std::memcpy(&x, &f, 4);
  const uint32_t sign = (x >> 16) & 0x8000u;
  int e = int((x >> 23) & 0xff) - 127 + 15;
  uint32_t m = x & 0x7fffffu;
  if (e <= 0) return uint16_t(sign);  // flush tiny values (not used here)
  if (e >= 31) return uint16_t(sign | 0x7c00u);
  uint32_t h = (uint32_t(e) << 10) | (m >> 13);
  const uint32_t rest = m & 0x1fffu;
  if (rest > 0x1000u || (rest == 0x1000u && (h & 1u))) ++h;
  return uint16_t(sign | h);
}

// One timed implementation of a shape. Either `part` (item t of T: a static split of the rows,
// run on the pool by pthreadpool_parallelize_1d with one item per thread; its thread CPU time is
// measured inside the item) or `whole` (one call that parallelises itself on the pool; CPU time is
// the process's, which includes the pool's idle spinning).
struct Impl {
  std::string name;
  std::function<void(int t)> part;
  std::function<void()> whole;
  const float* out = nullptr;
  std::vector<double> wall, cpu;
};

struct PartCall {
  const Impl* impl;
  double cpu[256];
};

void part_trampoline(void* ctx, size_t t) {
  PartCall& call = *static_cast<PartCall*>(ctx);
  timespec a, b;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &a);
  call.impl->part(int(t));
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &b);
  call.cpu[t] = (b.tv_sec - a.tv_sec) + 1e-9 * (b.tv_nsec - a.tv_nsec);
}

// Runs impl once; returns {wall seconds, CPU seconds}.
std::pair<double, double> run_once(const Impl& impl, pthreadpool_t pool, int threads) {
  if (impl.whole) {
    const double t0 = now_s(), c0 = cpu_s();
    impl.whole();
    const double c1 = cpu_s();
    return {now_s() - t0, c1 - c0};
  }
  PartCall call{&impl, {}};
  const double t0 = now_s();
  pthreadpool_parallelize_1d(pool, part_trampoline, &call, threads, 0);
  const double wall = now_s() - t0;
  double cpu = 0;
  for (int t = 0; t < threads; ++t) cpu += call.cpu[t];
  return {wall, cpu};
}

// Every repetition runs every implementation once, in an order rotated by one per repetition.
void time_interleaved(std::vector<Impl>& impls, const Options& o, pthreadpool_t pool) {
  for (int rep = 0; rep < o.warmup + o.reps; ++rep) {
    for (std::size_t s = 0; s < impls.size(); ++s) {
      Impl& im = impls[(s + rep) % impls.size()];
      const std::pair<double, double> t = run_once(im, pool, o.threads);
      if (rep < o.warmup) continue;
      im.wall.push_back(t.first);
      im.cpu.push_back(t.second);
    }
  }
}

// Median over repetitions of x[peer][rep] / x[this][rep] (paired: both measured in the same
// repetition, so slow drifts of a shared machine cancel).
double paired_ratio(const std::vector<double>& peer, const std::vector<double>& self) {
  std::vector<double> r;
  for (std::size_t i = 0; i < std::min(peer.size(), self.size()); ++i) r.push_back(peer[i] / self[i]);
  return median(r);
}

// Static row split of [0, m) into `threads` ranges, as the runtime does.
int split_begin(int m, int t, int threads) { return int(std::size_t(m) * t / threads); }

// ---- the fp32 section ----------------------------------------------------------------------------
struct Row {
  std::string shape;  // "MxKxN", or the conv's geometry
  std::string tag;
  std::string impl;
  double wall_ms, gflops, cpu_ms;
  double x_pool, x_rows_wall, x_rows_cpu;  // paired ratios to xnnpack-pool (wall), xnnpack-rows (wall, cpu)
  double max_rel_diff;                     // against the first implementation's output
};

std::vector<Row> run_fp32_section(const Options& o, pthreadpool_t pool) {
  std::vector<Row> rows;
  std::vector<Family> fams = o.families;
  if (o.reference) fams.insert(fams.begin(), Family::kReference);
  const int T = o.threads;
  for (const Shape& s : o.shapes) {
    const std::size_t mk = std::size_t(s.m) * s.k, nk = std::size_t(s.n) * s.k, mn = std::size_t(s.m) * s.n;
    const std::vector<float> a = random_floats(mk, 1, 1.0f);
    const std::vector<float> w = random_floats(nk, 2, 1.0f / std::sqrt(float(s.k)));
    const std::vector<float> bias = random_floats(s.n, 3, 0.1f);
    std::vector<Impl> impls;
    std::vector<std::vector<float>> outs(fams.size() + 2, std::vector<float>(mn, 0.0f));
    std::size_t next_out = 0;
    int pool_peer = -1, rows_peer = -1;

#if DVO_BENCH_HAVE_XNNPACK
    // xnnpack-pool: one operator, XNNPACK's own 2D tiling on the shared pool.
    xnn_operator_t op = nullptr;
    float* out_pool = outs[next_out++].data();
    if (xnn_create_fully_connected_nc_f32(s.k, s.n, s.k, s.n, w.data(), bias.data(), -INFINITY, INFINITY, 0, &op) !=
            xnn_status_success ||
        xnn_setup_fully_connected_nc_f32(op, s.m, a.data(), out_pool, pool) != xnn_status_success) {
      std::fprintf(stderr, "XNNPACK fully-connected f32 setup failed for %dx%dx%d\n", s.m, s.k, s.n);
      std::exit(1);
    }
    pool_peer = int(impls.size());
    impls.push_back({"xnnpack-pool", nullptr, [op, pool] { xnn_run_operator(op, pool); }, out_pool, {}, {}});
    // xnnpack-rows: the rows split like ours, one operator per thread (each packs its own copy of the
    // weights: this XNNPACK has no weights cache), run single-threaded inside the thread's item.
    std::vector<xnn_operator_t> row_ops(T, nullptr);
    float* out_rows = outs[next_out++].data();
    for (int t = 0; t < T; ++t) {
      const int b = split_begin(s.m, t, T), e = split_begin(s.m, t + 1, T);
      if (xnn_create_fully_connected_nc_f32(s.k, s.n, s.k, s.n, w.data(), bias.data(), -INFINITY, INFINITY, 0,
                                            &row_ops[t]) != xnn_status_success ||
          xnn_setup_fully_connected_nc_f32(row_ops[t], std::max(0, e - b), a.data() + std::size_t(b) * s.k,
                                           out_rows + std::size_t(b) * s.n, nullptr) != xnn_status_success) {
        std::fprintf(stderr, "XNNPACK fully-connected f32 setup failed for %dx%dx%d\n", s.m, s.k, s.n);
        std::exit(1);
      }
    }
    rows_peer = int(impls.size());
    impls.push_back({"xnnpack-rows", [&row_ops](int t) { xnn_run_operator(row_ops[t], nullptr); }, nullptr,
                     out_rows, {}, {}});
#endif

    std::vector<Buffer> packed;
    std::vector<dvo::kernels::PackedLinear> pl(fams.size());
    std::vector<std::vector<Buffer>> scratch(fams.size());
    for (std::size_t f = 0; f < fams.size(); ++f) {
      packed.push_back(alloc64(dvo::kernels::packed_linear_bytes(fams[f], WeightType::kF32, s.n, s.k)));
      dvo::kernels::pack_linear(fams[f], WeightType::kF32, w.data(), nullptr, bias.data(), s.n, s.k,
                                packed.back().get(), &pl[f]);
      const std::size_t sb = dvo::kernels::linear_scratch_bytes(pl[f], o.chunk > 0 ? o.chunk : s.m);
      for (int t = 0; t < T; ++t) scratch[f].push_back(alloc64(sb));
      float* out = outs[next_out++].data();
      const dvo::kernels::PackedLinear* lin = &pl[f];
      std::vector<Buffer>* scr = &scratch[f];
      const float* ap = a.data();
      const int chunk = o.chunk;
      if (o.dynamic_split) {
        // The runtime's schedule (ThreadPool::parallel_for): chunks of ceil(M / 4T) rows taken by
        // whichever thread is free. fp32 kernels need no scratch (checked), so no thread id is needed.
        if (sb != 0) {
          std::fprintf(stderr, "--split dynamic: %s fp32 needs kernel scratch\n", dvo::kernels::family_name(fams[f]));
          std::exit(1);
        }
        const int tile = (s.m + 4 * T - 1) / (4 * T);
        struct Ctx { const dvo::kernels::PackedLinear* lin; const float* a; float* out; Shape s; };
        auto ctx = std::make_shared<Ctx>(Ctx{lin, ap, out, s});
        impls.push_back({std::string(dvo::kernels::family_name(fams[f])) + "-dyn", nullptr,
                         [ctx, tile, pool] {
                           pthreadpool_parallelize_1d_tile_1d(
                               pool,
                               [](void* c, size_t b, size_t n) {
                                 const Ctx& x = *static_cast<const Ctx*>(c);
                                 dvo::kernels::linear_run(*x.lin, x.a, x.s.k, x.out, x.s.n, 1.0f, false, int(b),
                                                          int(b + n), nullptr);
                               },
                               ctx.get(), size_t(ctx->s.m), size_t(tile), 0);
                         },
                         out, {}, {}});
        continue;
      }
      impls.push_back({dvo::kernels::family_name(fams[f]),
                       [lin, scr, ap, out, s, T, chunk](int t) {
                         const int b = split_begin(s.m, t, T), e = split_begin(s.m, t + 1, T);
                         const int step = chunk > 0 ? chunk : std::max(1, e - b);
                         for (int r = b; r < e; r += step)
                           dvo::kernels::linear_run(*lin, ap, s.k, out, s.n, 1.0f, false, r, std::min(e, r + step),
                                                    (*scr)[t].get());
                       },
                       nullptr, out, {}, {}});
    }

    // Check every output against the first implementation's, relative to |x| + 1 (values are O(1)).
    std::vector<double> diff(impls.size(), 0.0);
    for (const Impl& im : impls) run_once(im, pool, T);
    for (std::size_t i = 1; i < impls.size(); ++i) {
      double worst = 0;
      for (std::size_t e = 0; e < mn; ++e) {
        const double x = impls[0].out[e], y = impls[i].out[e];
        worst = std::max(worst, std::fabs(x - y) / (std::fabs(x) + 1.0));
      }
      diff[i] = worst;
    }
    time_interleaved(impls, o, pool);

    const double flop = 2.0 * s.m * s.k * s.n;
    for (std::size_t i = 0; i < impls.size(); ++i) {
      const Impl& im = impls[i];
      const double wall = median(im.wall);
      Row r{std::to_string(s.m) + "x" + std::to_string(s.k) + "x" + std::to_string(s.n), s.tag, im.name, wall * 1e3, flop / wall / 1e9, median(im.cpu) * 1e3, NAN, NAN, NAN, diff[i]};
      if (pool_peer >= 0) r.x_pool = paired_ratio(impls[pool_peer].wall, im.wall);
      if (rows_peer >= 0) {
        r.x_rows_wall = paired_ratio(impls[rows_peer].wall, im.wall);
        r.x_rows_cpu = paired_ratio(impls[rows_peer].cpu, im.cpu);
      }
      rows.push_back(r);
    }
#if DVO_BENCH_HAVE_XNNPACK
    xnn_delete_operator(op);
    for (xnn_operator_t rop : row_ops) xnn_delete_operator(rop);
#endif
  }
  return rows;
}

// ---- the conv section (DPT head) ---------------------------------------------------------------
// 3x3 convolutions of the DPT head at 320x256 (grid 16x20, ViT-B hook dims 96/192/384/768, 256
// features), fp32 and fp16 weights, against XNNPACK's convolution2d_nhwc_f32 on the shared pool
// (XNNPACK has no residual input: none is used here). Ours: output rows split statically over the
// threads with conv2d_run, as the runtime does.
struct ConvShape {
  int h, w, cin, cout, stride;
  const char* what;
};

std::vector<Row> run_conv_section(const Options& o, pthreadpool_t pool) {
  const ConvShape shapes[] = {{64, 80, 256, 256, 1, "refinenet1 unit"}, {32, 40, 256, 256, 1, "refinenet2 unit"},
                              {64, 80, 96, 256, 1, "layer1_rn"},        {16, 20, 768, 768, 2, "act_postprocess[3] down"},
                              {128, 160, 256, 128, 1, "head0"},         {256, 320, 128, 32, 1, "head2"}};
  std::vector<Row> rows;
  const int T = o.threads;
  for (const ConvShape& cs : shapes) {
    const int k = 3, pad = 1;
    const int oh = (cs.h + 2 * pad - k) / cs.stride + 1, ow = (cs.w + 2 * pad - k) / cs.stride + 1;
    const std::size_t out_n = std::size_t(oh) * ow * cs.cout;
    const std::vector<float> in = random_floats(std::size_t(cs.h) * cs.w * cs.cin, 11, 1.0f);
    const std::vector<float> wf = random_floats(std::size_t(cs.cout) * k * k * cs.cin, 12, 0.05f);
    std::vector<uint16_t> wh(wf.size());
    for (std::size_t i = 0; i < wf.size(); ++i) wh[i] = half_bits(wf[i]);
    const std::vector<float> bias = random_floats(cs.cout, 13, 0.1f);
    std::vector<std::vector<float>> outs(1 + 3 * o.families.size(), std::vector<float>(out_n, 0.0f));
    std::size_t next_out = 0;
    std::vector<Impl> impls;
    int peer = -1;
#if DVO_BENCH_HAVE_XNNPACK
    xnn_operator_t op = nullptr;
    float* xo = outs[next_out++].data();
    if (xnn_create_convolution2d_nhwc_f32(pad, pad, pad, pad, k, k, cs.stride, cs.stride, 1, 1, 1, cs.cin, cs.cout,
                                          cs.cin, cs.cout, wf.data(), bias.data(), -INFINITY, INFINITY, 0,
                                          &op) != xnn_status_success ||
        xnn_setup_convolution2d_nhwc_f32(op, 1, cs.h, cs.w, in.data(), xo, pool) != xnn_status_success) {
      std::fprintf(stderr, "XNNPACK convolution f32 setup failed\n");
      std::exit(1);
    }
    peer = 0;
    impls.push_back({"xnnpack-pool", nullptr, [op, pool] { xnn_run_operator(op, pool); }, xo, {}, {}});
#endif
    // int8: weights per output channel, the input per tensor (the runtime quantises the input map
    // in an op of its own before the convolution; only the convolution is timed here).
    std::vector<int8_t> wq(wf.size());
    std::vector<float> wscale(cs.cout);
    const std::size_t taps = std::size_t(k) * k * cs.cin;
    for (int co = 0; co < cs.cout; ++co) {
      float amax = 0.0f;
      for (std::size_t i = 0; i < taps; ++i) amax = std::max(amax, std::fabs(wf[co * taps + i]));
      wscale[co] = amax > 0 ? amax / 127.0f : 1.0f;
      for (std::size_t i = 0; i < taps; ++i) wq[co * taps + i] = static_cast<int8_t>(std::lrint(wf[co * taps + i] / wscale[co]));
    }
    const dvo::kernels::InputScale in_scale =
        dvo::kernels::dynamic_input_scale(dvo::kernels::conv_input_absmax(in.data(), 0, in.size(), false));
    std::vector<std::vector<int8_t>> in_q;
    in_q.reserve(o.families.size());  // the items hold pointers into it
    std::vector<Buffer> packed;
    std::vector<std::unique_ptr<dvo::kernels::PackedConv>> pcs;
    std::vector<std::vector<Buffer>> scratch;
    scratch.reserve(3 * o.families.size());  // the items hold pointers into it
    for (Family f : o.families) {
      for (WeightType t : {WeightType::kF32, WeightType::kF16, WeightType::kS8}) {
        if (t == WeightType::kS8 && !dvo::kernels::family_has_conv(f, t)) continue;
        packed.push_back(alloc64(dvo::kernels::packed_conv_bytes(f, t, cs.cout, k, cs.cin)));
        pcs.push_back(std::make_unique<dvo::kernels::PackedConv>());
        const void* w = t == WeightType::kF16 ? static_cast<const void*>(wh.data())
                        : t == WeightType::kS8 ? static_cast<const void*>(wq.data())
                                               : static_cast<const void*>(wf.data());
        dvo::kernels::pack_conv(f, t, w, t == WeightType::kS8 ? wscale.data() : nullptr, bias.data(), cs.cout, k,
                                cs.cin, packed.back().get(), pcs.back().get());
        scratch.emplace_back();
        for (int i = 0; i < T; ++i) scratch.back().push_back(alloc64(dvo::kernels::conv_scratch_bytes(*pcs.back(), cs.w)));
        float* out = outs[next_out++].data();
        const dvo::kernels::PackedConv* pc = pcs.back().get();
        std::vector<Buffer>* scr = &scratch.back();
        dvo::kernels::ConvIo io;
        io.in = in.data();
        io.in_h = cs.h;
        io.in_w = cs.w;
        io.out = out;
        io.out_h = oh;
        io.out_w = ow;
        io.stride = cs.stride;
        io.pad = pad;
        if (t == WeightType::kS8) {
          const int cpad = pcs.back()->in_c_pad;
          in_q.emplace_back(std::size_t(cs.h) * cs.w * cpad);
          dvo::kernels::quantize_conv_input(in.data(), 0, std::size_t(cs.h) * cs.w, cs.cin, cpad, in_scale.inv, false,
                                            in_q.back().data());
          io.in_q = in_q.back().data();
          io.in_scale = in_scale.scale;
          io.in_inv = in_scale.inv;
        }
        const char* type_name = t == WeightType::kF16 ? " f16" : t == WeightType::kS8 ? " s8" : " f32";
        impls.push_back({std::string(dvo::kernels::family_name(f)) + type_name,
                         [pc, scr, io, oh, T](int i) {
                           dvo::kernels::conv2d_run(*pc, io, split_begin(oh, i, T), split_begin(oh, i + 1, T),
                                                    (*scr)[i].get());
                         },
                         nullptr, out, {}, {}});
      }
    }
    std::vector<double> diff(impls.size(), 0.0);
    for (const Impl& im : impls) run_once(im, pool, T);
    for (std::size_t i = 1; i < impls.size(); ++i)
      for (std::size_t e = 0; e < out_n; ++e)
        diff[i] = std::max(diff[i], std::fabs(double(impls[0].out[e]) - impls[i].out[e]) /
                                        (std::fabs(double(impls[0].out[e])) + 1.0));
    time_interleaved(impls, o, pool);
    const double flop = 2.0 * oh * ow * cs.cout * k * k * cs.cin;
    char label[160];
    std::snprintf(label, sizeof label, "%dx%dx%d->%d s%d (%s)", cs.h, cs.w, cs.cin, cs.cout, cs.stride, cs.what);
    for (std::size_t i = 0; i < impls.size(); ++i) {
      const double wall = median(impls[i].wall);
      Row r{label, "dpt", impls[i].name, wall * 1e3, flop / wall / 1e9, median(impls[i].cpu) * 1e3, NAN, NAN, NAN,
            diff[i]};
      if (peer >= 0) r.x_pool = paired_ratio(impls[peer].wall, impls[i].wall);
      rows.push_back(r);
    }
#if DVO_BENCH_HAVE_XNNPACK
    xnn_delete_operator(op);
#endif
  }
  return rows;
}

using SectionFn = std::vector<Row> (*)(const Options&, pthreadpool_t);
struct Section {
  const char* name;
  SectionFn fn;
};
// Add further sections (int8 / fp16 Linear) here; --sections picks them by name.
const Section kSections[] = {{"fp32", run_fp32_section}, {"conv", run_conv_section}};

// ---- options -------------------------------------------------------------------------------------
std::vector<Shape> vit_shapes() {
  return {{320, 768, 2304, "vit"}, {320, 768, 768, "vit"}, {320, 768, 3072, "vit"}, {320, 3072, 768, "vit"}};
}
std::vector<Shape> decoder_shapes() {
  return {{320, 512, 1536, "decoder"}, {320, 512, 512, "decoder"}, {320, 512, 2048, "decoder"},
          {320, 2048, 512, "decoder"}};
}

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::size_t b = 0;
  while (b <= s.size()) {
    const std::size_t e = s.find(sep, b);
    out.push_back(s.substr(b, e == std::string::npos ? std::string::npos : e - b));
    if (e == std::string::npos) break;
    b = e + 1;
  }
  return out;
}

[[noreturn]] void usage(const char* msg) {
  std::fprintf(stderr,
               "%s\nusage: dvo_gemm_bench [--threads T] [--reps R] [--warmup W] [--shapes vit|decoder|all|MxKxN,...]\n"
               "                      [--families f1,f2] [--chunk ROWS] [--split static|dynamic] [--reference]\n"
               "                      [--sections fp32,conv] [--json FILE]\n",
               msg);
  std::exit(2);
}

Options parse(int argc, char** argv) {
  Options o;
  std::string shapes = "all", families;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) usage(("missing value for " + arg).c_str());
      return argv[++i];
    };
    if (arg == "--threads") o.threads = std::min(256, std::max(1, std::atoi(value().c_str())));
    else if (arg == "--reps") o.reps = std::max(1, std::atoi(value().c_str()));
    else if (arg == "--warmup") o.warmup = std::max(0, std::atoi(value().c_str()));
    else if (arg == "--chunk") o.chunk = std::max(0, std::atoi(value().c_str()));
    else if (arg == "--split") {
      const std::string v = value();
      if (v != "static" && v != "dynamic") usage(("--split takes static or dynamic, not " + v).c_str());
      o.dynamic_split = v == "dynamic";
    }
    else if (arg == "--shapes") shapes = value();
    else if (arg == "--families") families = value();
    else if (arg == "--reference") o.reference = true;
    else if (arg == "--json") o.json = value();
    else if (arg == "--sections") o.sections = split(value(), ',');
    else usage(("unknown argument " + arg).c_str());
  }
  for (const std::string& s : split(shapes, ',')) {
    if (s == "all" || s == "vit") for (const Shape& x : vit_shapes()) o.shapes.push_back(x);
    if (s == "all" || s == "decoder") for (const Shape& x : decoder_shapes()) o.shapes.push_back(x);
    if (s != "all" && s != "vit" && s != "decoder") {
      Shape x{0, 0, 0, "custom"};
      if (std::sscanf(s.c_str(), "%dx%dx%d", &x.m, &x.k, &x.n) != 3 || x.m <= 0 || x.k <= 0 || x.n <= 0)
        usage(("bad shape " + s).c_str());
      o.shapes.push_back(x);
    }
  }
  if (families.empty()) {
    for (Family f : dvo::kernels::kAllFamilies)
      if (f != Family::kReference && dvo::kernels::family_runs_here(f)) o.families.push_back(f);
  } else {
    for (const std::string& name : split(families, ',')) {
      Family f;
      if (!dvo::kernels::parse_family(name.c_str(), &f)) usage(("unknown family " + name).c_str());
      if (!dvo::kernels::family_runs_here(f)) {
        std::fprintf(stderr, "family %s does not run here: skipped\n", name.c_str());
        continue;
      }
      o.families.push_back(f);
    }
  }
  return o;
}

}  // namespace

int main(int argc, char** argv) {
  const Options o = parse(argc, argv);
#if DVO_BENCH_HAVE_XNNPACK
  if (xnn_initialize(nullptr) != xnn_status_success) {
    std::fprintf(stderr, "xnn_initialize failed\n");
    return 1;
  }
  const char* peer = "xnnpack";
#else
  const char* peer = "none (built without XNNPACK: ratios are against the first family)";
#endif
  pthreadpool_t pool = pthreadpool_create(o.threads);
  std::printf("dvo_gemm_bench: %d threads (one pthreadpool, shared), %d reps + %d warmup, interleaved, "
              "chunk %d rows, peer %s\n",
              o.threads, o.reps, o.warmup, o.chunk, peer);

  std::string json = "{\"threads\": " + std::to_string(o.threads) + ", \"reps\": " + std::to_string(o.reps) +
                     ", \"chunk\": " + std::to_string(o.chunk) + ", \"sections\": {";
  bool first_section = true;
  for (const Section& sec : kSections) {
    if (!o.sections.empty() && std::find(o.sections.begin(), o.sections.end(), sec.name) == o.sections.end()) continue;
    const std::vector<Row> rows = sec.fn(o, pool);
    std::printf("\n[%s]\n| shape | impl | wall ms | GFLOP/s | x xnnpack-pool | x xnnpack-rows | cpu ms | "
                "x xnnpack-rows (cpu) | max diff |\n|---|---|---:|---:|---:|---:|---:|---:|---:|\n",
                sec.name);
    json += std::string(first_section ? "" : ", ") + "\"" + sec.name + "\": [";
    first_section = false;
    for (std::size_t i = 0; i < rows.size(); ++i) {
      const Row& r = rows[i];
      std::printf("| %s | %s | %.3f | %.1f | %.3f | %.3f | %.3f | %.3f | %.1e |\n", r.shape.c_str(), r.impl.c_str(), r.wall_ms, r.gflops, r.x_pool, r.x_rows_wall, r.cpu_ms, r.x_rows_cpu,
                  r.max_rel_diff);
      char buf[640];
      std::snprintf(buf, sizeof(buf),
                    "%s{\"shape\": \"%s\", \"tag\": \"%s\", \"impl\": \"%s\", \"wall_ms\": %.4f, "
                    "\"gflops\": %.2f, \"x_xnnpack_pool\": %.4f, \"x_xnnpack_rows\": %.4f, \"cpu_ms\": %.4f, "
                    "\"x_xnnpack_rows_cpu\": %.4f, \"max_rel_diff\": %.3e}",
                    i ? ", " : "", r.shape.c_str(), r.tag.c_str(), r.impl.c_str(), r.wall_ms,
                    r.gflops, std::isnan(r.x_pool) ? 0.0 : r.x_pool, std::isnan(r.x_rows_wall) ? 0.0 : r.x_rows_wall,
                    r.cpu_ms, std::isnan(r.x_rows_cpu) ? 0.0 : r.x_rows_cpu, r.max_rel_diff);
      json += buf;
    }
    json += "]";
    std::fflush(stdout);
  }
  json += "}}\n";
  if (!o.json.empty()) {
    FILE* f = std::fopen(o.json.c_str(), "w");
    if (!f) {
      std::fprintf(stderr, "cannot write %s\n", o.json.c_str());
      return 1;
    }
    std::fputs(json.c_str(), f);
    std::fclose(f);
  }
  pthreadpool_destroy(pool);
  return 0;
}
