// The peak probe of peak_probe.h. Each kernel keeps 16 (12 for AVX2) independent accumulator
// chains in registers, enough to cover the FMA / vpdpbusd latency on every pipe of current x86
// cores, and runs a fixed number of iterations per call; a thread calls it until `seconds` have
// passed. Each kernel is compiled for its own ISA with __attribute__((target)) and only called
// after cpuid said the CPU (and the OS, for the wide register state) supports it.
#include "peak_probe.h"

#include <sched.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <thread>

#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>
#include <immintrin.h>
#define DVO_BENCH_X86 1
// GCC 12's _mm512_set1_* expand through _mm512_undefined_*, which -Wuninitialized flags.
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif

namespace dvo_bench {
namespace {

using Clock = std::chrono::steady_clock;
constexpr long kItersPerCall = 1 << 16;

#if DVO_BENCH_X86
uint64_t read_xcr0() {
  uint32_t lo = 0, hi = 0;
  __asm__ volatile("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
  return (uint64_t(hi) << 32) | lo;
}

// Each returns the operations done (a multiply-add = 2) and stores a checksum so the chains stay live.
__attribute__((target("avx512f"))) double fma_avx512(long iters, float* sink) {
  __m512 acc[16];
  for (int j = 0; j < 16; ++j) acc[j] = _mm512_set1_ps(0.5f + 0.01f * j);
  const __m512 b = _mm512_set1_ps(0.9999f), c = _mm512_set1_ps(1e-4f);
  for (long i = 0; i < iters; ++i) {
#pragma GCC unroll 16
    for (int j = 0; j < 16; ++j) acc[j] = _mm512_fmadd_ps(acc[j], b, c);
  }
  __m512 s = acc[0];
  for (int j = 1; j < 16; ++j) s = _mm512_add_ps(s, acc[j]);
  *sink += _mm512_reduce_add_ps(s);
  return double(iters) * 16 * 16 * 2;
}

__attribute__((target("avx2,fma"))) double fma_avx2(long iters, float* sink) {
  __m256 acc[12];
  for (int j = 0; j < 12; ++j) acc[j] = _mm256_set1_ps(0.5f + 0.01f * j);
  const __m256 b = _mm256_set1_ps(0.9999f), c = _mm256_set1_ps(1e-4f);
  for (long i = 0; i < iters; ++i) {
#pragma GCC unroll 12
    for (int j = 0; j < 12; ++j) acc[j] = _mm256_fmadd_ps(acc[j], b, c);
  }
  __m256 s = acc[0];
  for (int j = 1; j < 12; ++j) s = _mm256_add_ps(s, acc[j]);
  alignas(32) float v[8];
  _mm256_store_ps(v, s);
  for (float x : v) *sink += x;
  return double(iters) * 12 * 8 * 2;
}

// vpdpbusd: per 32-bit lane, 4 u8 x s8 products summed into the accumulator (int32 wraps: fine).
__attribute__((target("avx512f,avx512vnni"))) double vnni_avx512(long iters, float* sink) {
  __m512i acc[16];
  for (int j = 0; j < 16; ++j) acc[j] = _mm512_set1_epi32(j);
  const __m512i a = _mm512_set1_epi8(3), b = _mm512_set1_epi8(-5);
  for (long i = 0; i < iters; ++i) {
#pragma GCC unroll 16
    for (int j = 0; j < 16; ++j) acc[j] = _mm512_dpbusd_epi32(acc[j], a, b);
  }
  __m512i s = acc[0];
  for (int j = 1; j < 16; ++j) s = _mm512_add_epi32(s, acc[j]);
  *sink += float(_mm512_reduce_add_epi32(s));
  return double(iters) * 16 * 64 * 2;
}

__attribute__((target("avx2,avxvnni"))) double vnni_avx(long iters, float* sink) {
  __m256i acc[12];
  for (int j = 0; j < 12; ++j) acc[j] = _mm256_set1_epi32(j);
  const __m256i a = _mm256_set1_epi8(3), b = _mm256_set1_epi8(-5);
  for (long i = 0; i < iters; ++i) {
#pragma GCC unroll 12
    for (int j = 0; j < 12; ++j) acc[j] = _mm256_dpbusd_avx_epi32(acc[j], a, b);
  }
  __m256i s = acc[0];
  for (int j = 1; j < 12; ++j) s = _mm256_add_epi32(s, acc[j]);
  alignas(32) int32_t v[8];
  _mm256_store_si256(reinterpret_cast<__m256i*>(v), s);
  for (int32_t x : v) *sink += float(x);
  return double(iters) * 12 * 32 * 2;
}
#endif

using Kernel = double (*)(long, float*);

// `threads` threads run `kernel` together for `seconds`; returns operations per second / 1e9.
double run_probe(Kernel kernel, int threads, double seconds, const std::vector<int>& cpus) {
  std::atomic<int> ready{0};
  std::atomic<bool> go{false};
  std::vector<double> ops(threads, 0.0), secs(threads, 0.0);
  std::vector<float> sinks(threads * 16, 0.0f);
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) {
    pool.emplace_back([&, t] {
      if (!cpus.empty()) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpus[t % cpus.size()], &set);
        sched_setaffinity(0, sizeof(set), &set);  // best effort: the probe runs either way
      }
      kernel(256, &sinks[t * 16]);  // warm the unit up (AVX-512 frequency licence, caches)
      ready.fetch_add(1);
      while (!go.load(std::memory_order_acquire)) {
      }
      const auto start = Clock::now();
      double done = 0, elapsed = 0;
      do {
        done += kernel(kItersPerCall, &sinks[t * 16]);
        elapsed = std::chrono::duration<double>(Clock::now() - start).count();
      } while (elapsed < seconds);
      ops[t] = done;
      secs[t] = elapsed;
    });
  }
  while (ready.load() < threads) std::this_thread::yield();
  go.store(true, std::memory_order_release);
  for (auto& th : pool) th.join();
  double total = 0, longest = 0;
  for (int t = 0; t < threads; ++t) {
    total += ops[t];
    longest = std::max(longest, secs[t]);
  }
  return longest > 0 ? total / longest / 1e9 : 0.0;
}

}  // namespace

CpuFeatures detect_cpu_features() {
  CpuFeatures f;
#if DVO_BENCH_X86
  unsigned a = 0, b = 0, c = 0, d = 0;
  if (!__get_cpuid(1, &a, &b, &c, &d)) return f;
  const bool osxsave = (c >> 27) & 1, avx = (c >> 28) & 1, fma = (c >> 12) & 1;
  if (!osxsave || !avx) return f;
  const uint64_t xcr0 = read_xcr0();
  const bool ymm_state = (xcr0 & 0x6) == 0x6;         // SSE + AVX state saved by the OS
  const bool zmm_state = (xcr0 & 0xE6) == 0xE6;       // + opmask, ZMM0-15 upper, ZMM16-31
  unsigned a7 = 0, b7 = 0, c7 = 0, d7 = 0;
  if (!__get_cpuid_count(7, 0, &a7, &b7, &c7, &d7)) return f;
  unsigned a71 = 0, b71 = 0, c71 = 0, d71 = 0;
  const bool leaf71 = a7 >= 1 && __get_cpuid_count(7, 1, &a71, &b71, &c71, &d71);
  f.avx2_fma = ymm_state && fma && ((b7 >> 5) & 1);
  f.avx512f = zmm_state && ((b7 >> 16) & 1);
  f.avx512_vnni = f.avx512f && ((c7 >> 11) & 1);
  f.avx_vnni = f.avx2_fma && leaf71 && ((a71 >> 4) & 1);
#endif
  return f;
}

PeakResult measure_peak(int threads, double seconds, const std::vector<int>& cpus) {
  PeakResult r;
  r.threads = threads = std::max(1, threads);
  r.seconds_each = seconds;
#if DVO_BENCH_X86
  const CpuFeatures f = detect_cpu_features();
  if (f.avx512f) {
    r.fp32_isa = "avx512f";
    r.fp32_gflops = run_probe(fma_avx512, threads, seconds, cpus);
  } else if (f.avx2_fma) {
    r.fp32_isa = "avx2+fma";
    r.fp32_gflops = run_probe(fma_avx2, threads, seconds, cpus);
  }
  if (f.avx512_vnni) {
    r.int8_isa = "avx512-vnni";
    r.int8_gops = run_probe(vnni_avx512, threads, seconds, cpus);
  } else if (f.avx_vnni) {
    r.int8_isa = "avx-vnni";
    r.int8_gops = run_probe(vnni_avx, threads, seconds, cpus);
  }
#else
  (void)cpus;
#endif
  return r;
}

}  // namespace dvo_bench
