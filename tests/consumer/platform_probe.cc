// What the kernel dispatcher sees here (or on the CPU qemu emulates): the CPU features, the kernel
// families that are in this build and run on this CPU, and the one DVO_KERNELS_AUTO picks.
// Test deploy.platform_probe (tests/firmware_tests.cmake); scripts/ci_arm.sh prints it per qemu CPU
// model and checks the feature bits. Always exits 0: it reports, the checks live in the script.
#include <cstdio>
#include <cstdlib>

#include "dvo/kernels/cpu.h"
#include "dvo/kernels/linear.h"

int main() {
  using namespace dvo::kernels;
  const CpuFeatures& c = cpu_features();
#if defined(__aarch64__)
  const char* arch = "aarch64";
#elif defined(__arm__)
  const char* arch = "arm";
#elif defined(__x86_64__)
  const char* arch = "x86_64";
#else
  const char* arch = "other";
#endif
  std::printf("platform: arch %s\n", arch);
  std::printf("platform: cpu neon=%d dotprod=%d fp16_arith=%d i8mm=%d avx2=%d fma=%d f16c=%d avx512f=%d avx512vnni=%d "
              "avxvnni=%d\n",
              c.neon, c.dotprod, c.fp16_arith, c.i8mm, c.avx2, c.fma, c.f16c, c.avx512f, c.avx512vnni, c.avxvnni);
  std::printf("platform: families that run here:");
  for (int i = 0; i < kNumFamilies; ++i)
    if (family_runs_here(static_cast<Family>(i))) std::printf(" %s", family_name(static_cast<Family>(i)));
  std::printf("\n");
  const char* env = std::getenv("DVO_KERNELS");
  std::printf("platform: DVO_KERNELS=%s\n", env && *env ? env : "(unset)");
  std::printf("platform: best_family=%s\n", family_name(best_family()));
  return 0;
}
