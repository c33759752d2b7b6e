// The x86 families' tables (internal/impl.h). Compiled without ISA flags: the tables themselves
// live in the family files, which are compiled for their ISA and only called after the
// dispatcher checked the CPU. A table whose `run` is null is not in this build.
#include "internal/impl.h"

namespace dvo::kernels::detail {

#if defined(__x86_64__)
extern const LinearImpl kX86Avx2LinearF32, kX86Avx2LinearF16, kX86Avx2LinearS8;
extern const LinearImpl kX86VnniLinearF32, kX86VnniLinearF16, kX86VnniLinearS8;
extern const ConvImpl kX86Avx2ConvF32, kX86Avx2ConvF16, kX86VnniConvF32, kX86VnniConvF16;
extern const FloatOps kX86Avx2FloatOps, kX86VnniFloatOps;

namespace {
template <typename T>
const T* present(const T& table) { return table.run ? &table : nullptr; }
}  // namespace

const LinearImpl* x86_avx2_linear(WeightType t) {
  switch (t) {
    case WeightType::kF32: return present(kX86Avx2LinearF32);
    case WeightType::kF16: return present(kX86Avx2LinearF16);
    case WeightType::kS8: return present(kX86Avx2LinearS8);
  }
  return nullptr;
}
const ConvImpl* x86_avx2_conv(WeightType t) {
  return t == WeightType::kF32 ? present(kX86Avx2ConvF32) : t == WeightType::kF16 ? present(kX86Avx2ConvF16) : nullptr;
}
const LinearImpl* x86_vnni_linear(WeightType t) {
  switch (t) {
    case WeightType::kF32: return present(kX86VnniLinearF32);
    case WeightType::kF16: return present(kX86VnniLinearF16);
    case WeightType::kS8: return present(kX86VnniLinearS8);
  }
  return nullptr;
}
const ConvImpl* x86_vnni_conv(WeightType t) {
  return t == WeightType::kF32 ? present(kX86VnniConvF32) : t == WeightType::kF16 ? present(kX86VnniConvF16) : nullptr;
}
const FloatOps* x86_avx2_float_ops() { return &kX86Avx2FloatOps; }
const FloatOps* x86_vnni_float_ops() { return &kX86VnniFloatOps; }
#else
const LinearImpl* x86_avx2_linear(WeightType) { return nullptr; }
const ConvImpl* x86_avx2_conv(WeightType) { return nullptr; }
const LinearImpl* x86_vnni_linear(WeightType) { return nullptr; }
const ConvImpl* x86_vnni_conv(WeightType) { return nullptr; }
const FloatOps* x86_avx2_float_ops() { return nullptr; }
const FloatOps* x86_vnni_float_ops() { return nullptr; }
#endif

}  // namespace dvo::kernels::detail
