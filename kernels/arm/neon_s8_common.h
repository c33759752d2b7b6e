// What the Arm int8 kernels share (arm_neon, arm_dotprod, arm_i8mm): the NEON twin of
// quantize_row_s8 and the Linear layers' dequantising epilogue (both in neon_s8.cc), the
// convolutions' epilogue (neon_conv.cc), so every family gives the reference's bits, and the
// arguments of one Linear call, as each micro-kernel reads them.
#pragma once

#include <arm_neon.h>

#include <cstddef>
#include <cstdint>

namespace dvo::kernels::detail {

float arm_quantize_row_neon(const float* a, int k, float static_scale, int8_t* q);
// c[0, valid) = alpha * (acc * sa * scales + bias) (+ c when accumulating), the reference's expression.
void arm_s8_epilogue4(int32x4_t acc, float sa, const float* scales, const float* bias, float alpha,
                      bool accumulate, float* c, int valid);

namespace conv {
struct Geometry;
}
// One pixel of an int8 convolution tile (neon_conv.cc): out[0, g.ncols) = the reference's
// float(acc) * (in_scale * scale) + bias + residual, relu, for the 16 exact sums in acc.
void arm_conv_s8_epilogue(const int32x4_t acc[4], const conv::Geometry& g, const float* residual, float* out);

struct ArmS8Args {
  const int8_t* qa;    // the quantised activations, in the kernel's own arrangement
  std::size_t qs;      // bytes between its row groups
  const float* sa;     // per-row activation scales
  const int8_t* w;     // the packed weights
  int blocks;          // k-blocks (or groups) per panel
  const float* scales; // per-column weight scales
  const float* bias;
  float* c;
  int ldc;
  float alpha;
  bool accumulate;
  int n;
};

}  // namespace dvo::kernels::detail
