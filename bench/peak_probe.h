// A short probe of this machine's arithmetic peak: dense independent FMA chains (fp32) and
// vpdpbusd chains (int8 dot products), each run by `threads` threads at once for `seconds`.
// The instruction set is chosen from cpuid (and the OS's saved register state, xgetbv):
// AVX-512F, else AVX2+FMA for fp32; AVX-512 VNNI, else AVX-VNNI for int8. Off x86 or without
// the instructions the figure is 0 and the ISA "none".
#pragma once

#include <string>
#include <vector>

namespace dvo_bench {

struct CpuFeatures {
  bool avx2_fma = false;
  bool avx512f = false;
  bool avx512_vnni = false;
  bool avx_vnni = false;
};
CpuFeatures detect_cpu_features();

struct PeakResult {
  double fp32_gflops = 0;   // FLOP/s / 1e9, a multiply-add = 2 FLOP
  std::string fp32_isa = "none";
  double int8_gops = 0;     // int8 multiply-adds * 2 / s / 1e9
  std::string int8_isa = "none";
  int threads = 0;
  double seconds_each = 0;
};

// Runs both probes; thread t is pinned to cpus[t % cpus.size()] when cpus is not empty.
PeakResult measure_peak(int threads, double seconds, const std::vector<int>& cpus);

}  // namespace dvo_bench
