// How a kernel family plugs into the dispatcher (kernels/dispatch.cc): per weight type, one table
// of its kernels. A family's source files (kernels/x86/, kernels/arm/) each define their tables;
// the family table in dispatch.cc lists them next to the layouts they read (internal/layouts.h).
#pragma once

#include "dvo/kernels/float_ops.h"
#include "dvo/kernels/linear.h"
#include "internal/common.h"
#include "internal/layouts.h"

namespace dvo::kernels::detail {

struct LinearImpl {
  LinearScratchFn scratch_bytes;
  LinearRunFn run;
};

struct ConvImpl {
  ConvScratchFn scratch_bytes;
  ConvRunFn run;
};

std::size_t no_linear_scratch(const PackedLinear&, int);
std::size_t no_conv_scratch(const PackedConv&, int);

// The tables, by family (the defining file in brackets). Referenced only from dispatch.cc's family
// table, and only in builds for the architecture that has them.
extern const LinearImpl kReferenceLinear[kNumWeightTypes];  // [reference/linear_ref.cc]
extern const ConvImpl kReferenceConvF32, kReferenceConvF16, kReferenceConvS8;
extern const LinearImpl kX86Avx2LinearF32, kX86Avx2LinearF16, kX86Avx2LinearS8;  // [x86/avx2_*.cc]
extern const ConvImpl kX86Avx2ConvF32, kX86Avx2ConvF16, kX86Avx2ConvS8;
extern const LinearImpl kX86VnniLinearF32, kX86VnniLinearF16, kX86VnniLinearS8;  // [x86/vnni_*.cc]
extern const ConvImpl kX86VnniConvF32, kX86VnniConvF16, kX86VnniConvS8;
extern const LinearImpl kArmNeonLinearF32, kArmNeonLinearF16, kArmNeonLinearS8;  // [arm/neon_*.cc]
extern const ConvImpl kArmNeonConvF32, kArmNeonConvF16, kArmNeonConvS8;
extern const LinearImpl kArmDotprodLinearF16, kArmDotprodLinearS8;  // [arm/dotprod_*.cc]
extern const ConvImpl kArmDotprodConvS8;
extern const LinearImpl kArmI8mmLinearS8;                           // [arm/i8mm_s8.cc]
// Float ops (float_ops.h): one table per ISA, shared by its families.
extern const FloatOps kReferenceFloatOps;  // [dispatch.cc]
extern const FloatOps kX86Avx2FloatOps;    // [x86/avx2_float_ops.cc] (AVX2 + FMA)
extern const FloatOps kX86VnniFloatOps;    // [x86/vnni_float_ops.cc] (AVX-512F attention)
extern const FloatOps kArmNeonFloatOps;    // [arm/neon_float_ops.cc]

// The AVX2 LayerNorm and GELU, shared by both x86 tables (kernels/x86/avx2_float_ops.cc).
void x86_avx2_layer_norm(const float* x, int ldx, const float* gamma, const float* beta, float eps, float* y,
                         int ldy, int dim, int row_begin, int row_end);
void x86_avx2_gelu(float* x, std::size_t n);
// The int8 convolution input's max and quantisation (AVX2), shared by both x86 tables
// (kernels/x86/avx2_s8.cc).
float x86_avx2_input_absmax(const float* in, std::size_t begin, std::size_t end, bool relu);
void x86_avx2_quantize_input(const float* in, std::size_t begin, std::size_t end, int in_c, int in_c_pad, float inv,
                             bool relu, int8_t* q);
// x86_vnni's int8 code path: AVX-512 VNNI (zmm) or AVX-VNNI (ymm), by the CPU's features or the
// test hook x86_vnni_s8_force_path (kernels/x86/vnni_s8.cc).
bool x86_vnni_s8_use_zmm();
// x86_vnni's int8 convolutions read their input as u8 (vpdpbusd). x86_u8_conv_run quantises the
// float input map itself (PackedConv::quantizes_input), a few rows at a time, into the thread's
// scratch as q + 128 with its zero padding written out (128: a real zero), and calls `rows`, the
// ISA's driver over kX86VnniConvS8Layout (kernels/x86/avx2_conv.cc), which then sees pad 0 and
// in_nonneg false: its tile subtracts 128 * col_sums.
using U8ConvRowsFn = void (*)(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end);
std::size_t x86_u8_conv_scratch(const PackedConv& w, int in_w);
void x86_u8_conv_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch,
                     U8ConvRowsFn rows);
void x86_avxvnni_conv_s8_rows(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end);  // avx2_conv.cc
// The AVX2 transposed convolution and bilinear resize, shared by both x86 tables
// (kernels/x86/avx2_float_ops.cc).
void x86_avx2_conv_transpose(const ref::ConvTranspose2dArgs& args, int oy_begin, int oy_end);
void x86_avx2_resize_bilinear(const float* in, int in_h, int in_w, int channels, float* out, int out_h, int out_w,
                              bool align_corners, int oy_begin, int oy_end);
// The AVX2 pose refinement rows, shared by both x86 tables (kernels/x86/avx2_pose_refine.cc).
void x86_avx2_pose_refine_rows(const ref::PoseRefineArgs& args, int y_begin, int y_end);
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
