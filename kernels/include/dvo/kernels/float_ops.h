// The float ops around the GEMMs that a kernel family may speed up: attention (with its softmax),
// LayerNorm and GELU; and the rows of the pose refinement's normal equations. One table per
// family; the runtime takes the table of the family its model was opened with (Model::float_ops()), so pinning a family (DVO_KERNELS) pins these ops as well.
//
// Contracts: the reference functions in reference.h. Differences a family may have against them
// (docs/KERNELS.md, "Float ops"):
//   layer_norm  bit-identical to the reference (the same double-precision lane order)
//   attention   float scores and softmax in another summation order, exp by a polynomial
//               (<= 2 ulp): |out - ref| <= 2e-5 * max |v| for unit-scale q and k
//   gelu        erf by Abramowitz-Stegun 7.1.26 (|error| <= 1.5e-7): |y - ref| <= 1e-6 * max(1, |x|)
//   input_absmax, quantize_input, conv_transpose, resize_bilinear  bit-identical
//   pose_refine_rows  each pixel's terms bit-identical, a row's sums in another order (lane sums):
//               the valid count exact, the cost within 1e-12 relative, H_ij within
//               1e-12 sqrt(H_ii H_jj) and g_i within 1e-12 sqrt(2 cost H_ii)
// Every family's result for a row depends only on that row's inputs, never on the row range or
// the thread, so 1 and N threads give identical bits.
#pragma once

#include <cstddef>

#include "dvo/kernels/linear.h"
#include "dvo/kernels/reference.h"

namespace dvo::kernels {

struct FloatOps {
  const char* name;
  // Attention of query rows [q_begin, q_end) of one head (ref::attention_f32's arguments); scratch
  // holds attention_scratch_floats(n_keys, head_dim) floats.
  void (*attention)(const ref::AttentionArgs& args, int head, int q_begin, int q_end, float* scratch);
  std::size_t (*attention_scratch_floats)(int n_keys, int head_dim);
  // As ref::layer_norm_f32 and ref::gelu_f32.
  void (*layer_norm)(const float* x, int ldx, const float* gamma, const float* beta, float eps, float* y, int ldy,
                     int dim, int row_begin, int row_end);
  void (*gelu)(float* x, std::size_t n);
  // As ref::pose_refine_rows.
  void (*pose_refine_rows)(const ref::PoseRefineArgs& args, int y_begin, int y_end);
  // As conv_input_absmax and quantize_conv_input (linear.h): the input of an int8 convolution;
  // bit-identical to them.
  float (*input_absmax)(const float* in, std::size_t begin, std::size_t end, bool relu);
  void (*quantize_input)(const float* in, std::size_t begin, std::size_t end, int in_c, int in_c_pad, float inv,
                         bool relu, int8_t* q);
  // As ref::conv_transpose2d_nhwc_f32 (the DPT head's k4s4 / k2s2 upsampling); bit-identical to it.
  void (*conv_transpose)(const ref::ConvTranspose2dArgs& args, int oy_begin, int oy_end);
  // As ref::resize_bilinear_nhwc_f32 (the DPT head's upsampling); bit-identical to it.
  void (*resize_bilinear)(const float* in, int in_h, int in_w, int channels, float* out, int out_h, int out_w,
                          bool align_corners, int oy_begin, int oy_end);
};

// The family's table; the reference table for a family without its own (or not in this build).
const FloatOps& float_ops(Family f);

}  // namespace dvo::kernels
