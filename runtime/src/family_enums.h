// The kernel family has three spellings: kernels::Family (the kernel library), dvo_kernels (the C
// API, with AUTO = 0 in front) and fb::Packing (the model file). They are one list: these
// conversions are the only places that cross between them, and the static_asserts below fail the
// build the moment one list gains, loses or reorders a family.
#pragma once

#include "dvo/dvo.h"
#include "dvo/kernels/linear.h"
#include "dvo_model_generated.h"

namespace dvo {

constexpr kernels::Family family_of(dvo_kernels k) { return static_cast<kernels::Family>(k - DVO_KERNELS_REFERENCE); }
constexpr kernels::Family family_of(fb::Packing p) { return static_cast<kernels::Family>(p); }
constexpr fb::Packing packing_of(kernels::Family f) { return static_cast<fb::Packing>(f); }

namespace family_enums_check {
using kernels::Family;
struct Row {
  Family family;
  dvo_kernels api;
  fb::Packing file;
};
constexpr Row kRows[] = {
    {Family::kReference, DVO_KERNELS_REFERENCE, fb::Packing::Reference},
    {Family::kX86Avx2, DVO_KERNELS_X86_AVX2, fb::Packing::X86Avx2},
    {Family::kX86Vnni, DVO_KERNELS_X86_VNNI, fb::Packing::X86Vnni},
    {Family::kArmNeon, DVO_KERNELS_ARM_NEON, fb::Packing::ArmNeon},
    {Family::kArmDotprod, DVO_KERNELS_ARM_DOTPROD, fb::Packing::ArmDotprod},
    {Family::kArmI8mm, DVO_KERNELS_ARM_I8MM, fb::Packing::ArmI8mm},
};
constexpr bool rows_agree() {
  for (int i = 0; i < kernels::kNumFamilies; ++i) {
    const Row& r = kRows[i];
    if (r.family != kernels::kAllFamilies[i] || family_of(r.api) != r.family || family_of(r.file) != r.family ||
        packing_of(r.family) != r.file)
      return false;
  }
  return true;
}
static_assert(sizeof(kRows) / sizeof(kRows[0]) == kernels::kNumFamilies, "one row per kernel family");
static_assert(rows_agree(), "kernels::Family, dvo_kernels and fb::Packing list the families in the same order");
static_assert(static_cast<int>(fb::Packing::MAX) == kernels::kNumFamilies - 1, "the schema has no extra packing");
static_assert(DVO_KERNELS_ARM_I8MM == kernels::kNumFamilies, "dvo_kernels has no extra family");
}  // namespace family_enums_check

}  // namespace dvo
