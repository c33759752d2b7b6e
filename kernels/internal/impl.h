// How a kernel family plugs into the dispatcher (kernels/dispatch.cc): one table of functions per
// (family, weight type). A family's source files (kernels/x86/, kernels/arm/) each define one
// table and return it from the registration function below; nullptr means "not in this build".
#pragma once

#include "dvo/kernels/float_ops.h"
#include "dvo/kernels/linear.h"

namespace dvo::kernels::detail {

struct LinearImpl {
  std::size_t (*packed_bytes)(int n, int k);
  void (*pack)(const void* weights, const float* scales, const float* bias, int n, int k, void* out,
               PackedLinear* result);
  std::size_t (*scratch_bytes)(const PackedLinear& w, int rows);
  void (*run)(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
              int m_begin, int m_end, void* scratch);
  // Optional: fills `result` for bytes already in this table's packed layout (written by
  // pack at conversion time), so a pre-packed model file is used in place.
  void (*view)(const void* packed, const float* bias, int n, int k, PackedLinear* result) = nullptr;
};

struct ConvImpl {
  std::size_t (*packed_bytes)(int out_c, int kernel, int in_c);
  void (*pack)(const void* weights_ohwi, const float* bias, int out_c, int kernel, int in_c, void* out,
               PackedConv* result);
  std::size_t (*scratch_bytes)(const PackedConv& w, int in_w);
  void (*run)(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch);
};

// Registration: one function per (family, type). Defined in the family's files.
const LinearImpl* reference_linear(WeightType t);   // kernels/reference/linear_ref.cc
const ConvImpl* reference_conv(WeightType t);
const LinearImpl* x86_avx2_linear(WeightType t);    // kernels/x86/
const ConvImpl* x86_avx2_conv(WeightType t);
const LinearImpl* x86_vnni_linear(WeightType t);
const ConvImpl* x86_vnni_conv(WeightType t);
const LinearImpl* arm_neon_linear(WeightType t);    // kernels/arm/
const ConvImpl* arm_neon_conv(WeightType t);
const LinearImpl* arm_dotprod_linear(WeightType t);
const ConvImpl* arm_dotprod_conv(WeightType t);
// Float ops (float_ops.h): one table per ISA, shared by its families.
const FloatOps* x86_avx2_float_ops();               // kernels/x86/avx2_float_ops.cc (AVX2 + FMA)
const FloatOps* x86_vnni_float_ops();               // kernels/x86/vnni_float_ops.cc (AVX-512F attention)
// The AVX2 LayerNorm and GELU, shared by both x86 tables (kernels/x86/avx2_float_ops.cc).
void x86_avx2_layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float eps, float* y,
                         int ldy, int dim, int row_begin, int row_end);
void x86_avx2_gelu(float* x, std::size_t n);
// The AVX2 pose refinement rows, shared by both x86 tables (kernels/x86/avx2_pose_refine.cc).
void x86_avx2_pose_refine_rows(const ref::PoseRefineArgs& args, int y_begin, int y_end);
const FloatOps* arm_neon_float_ops();               // kernels/arm/neon_float_ops.cc
void arm_neon_pose_refine_rows(const ref::PoseRefineArgs& args, int y_begin, int y_end);  // arm/neon_pose_refine.cc

// Dynamic per-row int8 quantisation shared by every family, so all int8 kernels see the same
// integers (and agree bit for bit with the reference):
//   amax = max |a[i]|; scale = amax / 127 (1 when amax == 0); inv = 127 / amax (1 when amax == 0);
//   q[i] = clamp(nearbyint(a[i] * inv), -127, 127) (round half to even)
// With a static scale s: scale = s, inv = 1 / s.
float quantize_row_s8(const float* a, int k, float static_scale, int8_t* q);

// IEEE half <-> float, exact for every half value (portable, no F16C needed).
float half_to_float(uint16_t h);
uint16_t float_to_half(float f);  // round to nearest even

}  // namespace dvo::kernels::detail
