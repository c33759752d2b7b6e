// arm_neon convolutions of the DPT head (aarch64 NEON; NHWC input, OHWI weights), fp32 and fp16
// weights; arm_dotprod uses the same tables. The micro-tile of the shared convolution driver
// (internal/conv_driver.h has the loops, the padding and the determinism argument).
//
// Packed layout: kArmNeonF32Layout / kArmNeonF16Layout (internal/layouts.h): panels of 16 output
// channels as [ky][kx][ci][16]; fp16 kept half in memory and widened in the kernel (fcvtl /
// fcvtl2, baseline ARMv8).
//
// Micro-tile: up to 4 output pixels x 16 channels, 16 float32x4 accumulators: 4 input channels of
// a pixel are loaded at once and applied lane by lane (vfmaq_laneq_f32), a channel tail
// (in_c % 4) with the value duplicated — the same fused multiply-add, so the chain per element is
// the driver's.
#include "internal/conv_driver.h"
#include "internal/impl.h"

#if defined(__aarch64__)
#include <arm_neon.h>

#include <algorithm>
#include <cstdint>
#include <cstring>

namespace dvo::kernels::detail {
namespace {

using conv::Geometry;
using conv::Tile;

// The 16 weights of one (tap, ci), widened to fp32.
inline void load_w(const float* p, float32x4_t* b) {
  b[0] = vld1q_f32(p);
  b[1] = vld1q_f32(p + 4);
  b[2] = vld1q_f32(p + 8);
  b[3] = vld1q_f32(p + 12);
}
inline void load_w(const uint16_t* p, float32x4_t* b) {
  const float16x8_t h0 = vreinterpretq_f16_u16(vld1q_u16(p));
  const float16x8_t h1 = vreinterpretq_f16_u16(vld1q_u16(p + 8));
  b[0] = vcvt_f32_f16(vget_low_f16(h0));
  b[1] = vcvt_high_f32_f16(h0);
  b[2] = vcvt_f32_f16(vget_low_f16(h1));
  b[3] = vcvt_high_f32_f16(h1);
}

template <int L>
inline void fma_lane(float32x4_t* acc, const float32x4_t* b, float32x4_t av) {
  acc[0] = vfmaq_laneq_f32(acc[0], b[0], av, L);
  acc[1] = vfmaq_laneq_f32(acc[1], b[1], av, L);
  acc[2] = vfmaq_laneq_f32(acc[2], b[2], av, L);
  acc[3] = vfmaq_laneq_f32(acc[3], b[3], av, L);
}

struct NeonConvKernel {
  static constexpr int kNr = 16;  // output channels of a tile (4 q registers)
  static constexpr int kMr = 4;   // pixels of a tile
  static constexpr int kGroupPixels = 168;

  template <int MR, int PS, typename WT>
  static void tile(const Tile& t, const Geometry& g, const WT* __restrict w0) {
    float32x4_t acc[MR][4];
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r)
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) acc[r][j] = vdupq_n_f32(0.0f);
    const int cin = g.in_c;
    for (int ky = 0; ky < t.ky_n; ++ky) {
      for (int kx = 0; kx < t.kx_n; ++kx) {
        const float* ar[MR];
#pragma GCC unroll 4
        for (int r = 0; r < MR; ++r) ar[r] = t.in0 + r * t.pix_in + ky * g.row_in + std::ptrdiff_t(kx) * cin;
        const WT* b = w0 + (std::ptrdiff_t(ky) * g.kernel + kx) * cin * PS;
        int i = 0;
        for (; i + 4 <= cin; i += 4) {
          float32x4_t av[MR];
#pragma GCC unroll 4
          for (int r = 0; r < MR; ++r) av[r] = vld1q_f32(ar[r] + i);
          float32x4_t bv[4];
          load_w(b + std::ptrdiff_t(i) * PS, bv);
#pragma GCC unroll 4
          for (int r = 0; r < MR; ++r) fma_lane<0>(acc[r], bv, av[r]);
          load_w(b + std::ptrdiff_t(i + 1) * PS, bv);
#pragma GCC unroll 4
          for (int r = 0; r < MR; ++r) fma_lane<1>(acc[r], bv, av[r]);
          load_w(b + std::ptrdiff_t(i + 2) * PS, bv);
#pragma GCC unroll 4
          for (int r = 0; r < MR; ++r) fma_lane<2>(acc[r], bv, av[r]);
          load_w(b + std::ptrdiff_t(i + 3) * PS, bv);
#pragma GCC unroll 4
          for (int r = 0; r < MR; ++r) fma_lane<3>(acc[r], bv, av[r]);
        }
        for (; i < cin; ++i) {
          float32x4_t bv[4];
          load_w(b + std::ptrdiff_t(i) * PS, bv);
#pragma GCC unroll 4
          for (int r = 0; r < MR; ++r) {
            const float32x4_t av = vld1q_dup_f32(ar[r] + i);
#pragma GCC unroll 4
            for (int j = 0; j < 4; ++j) acc[r][j] = vfmaq_f32(acc[r][j], bv[j], av);
          }
        }
      }
    }
    // Epilogue through 16-float buffers when the panel is a tail (only the valid channels touched).
    const int nc = g.ncols;
    float bias_t[kNr] = {0.0f};
    if (g.bias) std::memcpy(bias_t, g.bias, nc * sizeof(float));
    float32x4_t bias[4];
#pragma GCC unroll 4
    for (int j = 0; j < 4; ++j) bias[j] = vld1q_f32(bias_t + 4 * j);
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) {
      float* o = t.out0 + r * t.pix_out;
      float res[kNr] = {0.0f}, v[kNr];
      if (t.res0) std::memcpy(res, t.res0 + r * t.pix_out, nc * sizeof(float));
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) {
        float32x4_t x = vaddq_f32(acc[r][j], bias[j]);
        if (t.res0) x = vaddq_f32(x, vld1q_f32(res + 4 * j));
        // torch.relu: v < 0 ? 0 : v (NaN and -0 pass).
        if (g.relu) x = vreinterpretq_f32_u32(vbicq_u32(vreinterpretq_u32_f32(x), vcltq_f32(x, vdupq_n_f32(0.0f))));
        vst1q_f32(v + 4 * j, x);
      }
      std::memcpy(o, v, nc * sizeof(float));
    }
  }
};
static_assert(NeonConvKernel::kNr == kArmNeonF32Layout.nr && NeonConvKernel::kNr == kArmNeonF16Layout.nr,
              "the tile is one panel of the layout");

template <typename WT>
void run_rows(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  conv::run<NeonConvKernel, NeonConvKernel::kNr, WT>(w, io, oy_begin, oy_end);
}

}  // namespace

extern const ConvImpl kArmNeonConvF32{no_conv_scratch, run_rows<float>};
extern const ConvImpl kArmNeonConvF16{no_conv_scratch, run_rows<uint16_t>};

}  // namespace dvo::kernels::detail

#endif  // __aarch64__
