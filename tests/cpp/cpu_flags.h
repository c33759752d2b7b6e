// The CPU features the kernel families depend on, as the operating system reports them, read here
// without the kernels' own detection (libcpuinfo + cpuid, kernels/dispatch.cc), so that the family
// tests can check what the dispatcher says runs here against an independent source:
//   Linux x86-64   the "flags" line of /proc/cpuinfo (the kernel clears what the OS does not save)
//   Linux aarch64  the auxiliary vector's HWCAP bits (qemu-user sets them from -cpu, while its
//                  /proc/cpuinfo may show the host's CPU)
//   elsewhere      no SIMD family applies: every feature false
#pragma once

#include <fstream>
#include <set>
#include <sstream>
#include <string>

#if defined(__aarch64__) && defined(__linux__)
#include <sys/auxv.h>
#endif

#include "dvo/kernels/cpu.h"
#include "dvo/kernels/linear.h"

namespace dvo_test {

// The features, in the kernels' struct. False and a message in *error when the source cannot be
// read; *source names it.
inline bool os_cpu_features(dvo::kernels::CpuFeatures* out, std::string* source, std::string* error) {
  dvo::kernels::CpuFeatures f;
#if defined(__x86_64__)
  *source = "/proc/cpuinfo flags";
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  std::set<std::string> flags;
  bool found = false;
  while (!found && std::getline(in, line)) {
    if (line.compare(0, 5, "flags") != 0 || line.find(':') == std::string::npos) continue;
    std::istringstream words(line.substr(line.find(':') + 1));
    for (std::string w; words >> w;) flags.insert(w);
    found = true;
  }
  if (!found) {
    *error = "no flags line in /proc/cpuinfo";
    return false;
  }
  auto has = [&](const char* name) { return flags.count(name) != 0; };
  f.avx2 = has("avx2");
  f.fma = has("fma");
  f.f16c = has("f16c");
  f.avx512f = has("avx512f");
  f.avx512bw = has("avx512bw");
  f.avx512vl = has("avx512vl");
  f.avx512vnni = has("avx512_vnni");
  f.avxvnni = has("avx_vnni");
#elif defined(__aarch64__) && defined(__linux__)
  *source = "getauxval(AT_HWCAP)";
  const unsigned long hwcap = getauxval(AT_HWCAP);
  // The bits of the kernel's uapi asm/hwcap.h: HWCAP_ASIMD, HWCAP_ASIMDHP, HWCAP_ASIMDDP, and
  // HWCAP2_I8MM of AT_HWCAP2.
  f.neon = (hwcap & (1UL << 1)) != 0;
  f.fp16_arith = (hwcap & (1UL << 10)) != 0;
  f.dotprod = (hwcap & (1UL << 20)) != 0;
  f.i8mm = f.neon && (getauxval(AT_HWCAP2) & (1UL << 13)) != 0;  // HWCAP2_I8MM
#else
  *source = "none (no SIMD kernel family for this architecture)";
#endif
  (void)error;
  *out = f;
  return true;
}

// What family `f` needs of the CPU (docs/KERNELS.md, "Kernel families"), from features `c`.
inline bool cpu_has_what_family_needs(dvo::kernels::Family f, const dvo::kernels::CpuFeatures& c) {
  using dvo::kernels::Family;
  switch (f) {
    case Family::kReference: return true;
    case Family::kX86Avx2: return c.avx2 && c.fma && c.f16c;
    case Family::kX86Vnni:  // AVX-512 VNNI (zmm), or AVX-VNNI on 256-bit registers
      return c.f16c && ((c.avx512f && c.avx512bw && c.avx512vl && c.avx512vnni) || (c.avxvnni && c.avx2 && c.fma));
    case Family::kArmNeon: return c.neon;
    case Family::kArmDotprod: return c.neon && c.dotprod;
    case Family::kArmI8mm: return c.neon && c.dotprod && c.i8mm;
  }
  return false;
}

}  // namespace dvo_test
