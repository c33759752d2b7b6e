// CPU features the kernel families depend on, detected once (libcpuinfo, plus cpuid for the
// AVX-VNNI bit that Debian's cpuinfo does not know).
#pragma once

#include <cstdint>

namespace dvo::kernels {

struct CpuFeatures {
  // x86
  bool avx2 = false, fma = false, f16c = false;
  bool avx512f = false, avx512bw = false, avx512vl = false, avx512vnni = false;
  bool avxvnni = false;
  // Arm
  bool neon = false, dotprod = false, fp16_arith = false, i8mm = false;
};

const CpuFeatures& cpu_features();

enum class Family : uint8_t;
// The family table's CPU check for family f on a CPU with features `cpu` (whether this build has
// f's kernels is family_has_linear's question).
bool family_cpu_check(Family f, const CpuFeatures& cpu);

}  // namespace dvo::kernels
