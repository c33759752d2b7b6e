// The Arm families' tables (internal/impl.h). Compiled without ISA flags (see x86/registry.cc).
// arm_dotprod shares arm_neon's fp32 kernels and convolutions: only its int8 and fp16 differ.
#include "internal/impl.h"

namespace dvo::kernels::detail {

#if defined(__aarch64__)
extern const LinearImpl kArmNeonLinearF32, kArmNeonLinearF16, kArmNeonLinearS8;
extern const LinearImpl kArmDotprodLinearF16, kArmDotprodLinearS8;
extern const ConvImpl kArmNeonConvF32, kArmNeonConvF16;
extern const FloatOps kArmNeonFloatOps;

namespace {
template <typename T>
const T* present(const T& table) { return table.run ? &table : nullptr; }
}  // namespace

const LinearImpl* arm_neon_linear(WeightType t) {
  switch (t) {
    case WeightType::kF32: return present(kArmNeonLinearF32);
    case WeightType::kF16: return present(kArmNeonLinearF16);
    case WeightType::kS8: return present(kArmNeonLinearS8);
  }
  return nullptr;
}
const ConvImpl* arm_neon_conv(WeightType t) {
  return t == WeightType::kF32 ? present(kArmNeonConvF32) : t == WeightType::kF16 ? present(kArmNeonConvF16) : nullptr;
}
const LinearImpl* arm_dotprod_linear(WeightType t) {
  switch (t) {
    case WeightType::kF32: return present(kArmNeonLinearF32);
    case WeightType::kF16: return present(kArmDotprodLinearF16);
    case WeightType::kS8: return present(kArmDotprodLinearS8);
  }
  return nullptr;
}
const ConvImpl* arm_dotprod_conv(WeightType t) { return arm_neon_conv(t); }
const FloatOps* arm_neon_float_ops() { return &kArmNeonFloatOps; }
#else
const LinearImpl* arm_neon_linear(WeightType) { return nullptr; }
const ConvImpl* arm_neon_conv(WeightType) { return nullptr; }
const LinearImpl* arm_dotprod_linear(WeightType) { return nullptr; }
const ConvImpl* arm_dotprod_conv(WeightType) { return nullptr; }
const FloatOps* arm_neon_float_ops() { return nullptr; }
#endif

}  // namespace dvo::kernels::detail
