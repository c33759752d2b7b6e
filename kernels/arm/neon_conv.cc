// arm_neon convolutions of the DPT head (aarch64 NEON; NHWC input, OHWI weights), fp32, fp16 and
// int8 weights; arm_dotprod and arm_i8mm use the same float tables (their int8: dotprod_conv.cc). The micro-tile of the shared convolution driver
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
#include <type_traits>

#include "arm/neon_s8_common.h"

namespace dvo::kernels::detail {
namespace {

using conv::Geometry;
using conv::Tile;
using conv::TileS8;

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

// int8 (kArmConvS8Layout: 16-channel panels, [ky][kx][ci / 4][16][4] bytes, then the scales),
// without dot product instructions: per 4-byte input group of a pixel (duplicated into every
// lane), smull / smull2 against 4 channels x 4 bytes give 8 int16 products (|q| <= 127: no
// overflow) and sadalp folds their pairs into int32, two partial sums per channel, added at the
// end: the exact int32 sums. Up to 3 pixels x 16 channels, 24 int32x4 accumulators.
struct NeonConvS8Kernel {
  static constexpr int kNr = 16;
  static constexpr int kMr = 3;
  static constexpr int kGroupPixels = 168;

  template <int MR, int PS, typename WT>
  static void tile(const TileS8& t, const Geometry& g, const WT* __restrict w0) {
    static_assert(std::is_same_v<WT, int8_t> && PS == kNr, "one panel per tile");
    int32x4_t lo[MR][4], hi[MR][4];  // channels 4j, 4j + 1 / 4j + 2, 4j + 3: two partial sums each
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r)
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) lo[r][j] = hi[r][j] = vdupq_n_s32(0);
    const int groups = g.in_c / 4;
    for (int ky = 0; ky < t.ky_n; ++ky) {
      for (int kx = 0; kx < t.kx_n; ++kx) {
        const int8_t* ar[MR];
#pragma GCC unroll 4
        for (int r = 0; r < MR; ++r) ar[r] = t.in0 + r * t.pix_in + ky * g.row_in + std::ptrdiff_t(kx) * g.in_c;
        const int8_t* b = w0 + (std::ptrdiff_t(ky) * g.kernel + kx) * g.in_c * PS;
        for (int gi = 0; gi < groups; ++gi) {
          int8x16_t wv[4];
#pragma GCC unroll 4
          for (int j = 0; j < 4; ++j) wv[j] = vld1q_s8(b + std::ptrdiff_t(gi) * 64 + 16 * j);
#pragma GCC unroll 4
          for (int r = 0; r < MR; ++r) {
            int32_t a4;
            std::memcpy(&a4, ar[r] + 4 * gi, 4);
            const int8x16_t av = vreinterpretq_s8_s32(vdupq_n_s32(a4));
#pragma GCC unroll 4
            for (int j = 0; j < 4; ++j) {
              lo[r][j] = vpadalq_s16(lo[r][j], vmull_s8(vget_low_s8(wv[j]), vget_low_s8(av)));
              hi[r][j] = vpadalq_s16(hi[r][j], vmull_high_s8(wv[j], av));
            }
          }
        }
      }
    }
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) {
      int32x4_t acc[4];
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) acc[j] = vpaddq_s32(lo[r][j], hi[r][j]);
      const float* res = t.res0 ? t.res0 + r * t.pix_out : nullptr;
      arm_conv_s8_epilogue(acc, g, res, t.out0 + r * t.pix_out);
    }
  }
};
static_assert(NeonConvS8Kernel::kNr == kArmConvS8Layout.nr && kArmConvS8Layout.kb == 4,
              "a tile is one panel of 4-byte channel groups");

void run_s8(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  conv::run<NeonConvS8Kernel, NeonConvS8Kernel::kNr, int8_t>(w, io, oy_begin, oy_end);
}

}  // namespace

void arm_conv_s8_epilogue(const int32x4_t acc[4], const conv::Geometry& g, const float* residual, float* out) {
  // A full slice reads and writes in place; a tail slice (ncols < 16) goes through 16-float copies
  // so no lane outside the valid channels is touched.
  const int nc = g.ncols;
  const bool full = nc == 16;
  float scale_t[16] = {0.0f}, bias_t[16] = {0.0f}, res_t[16] = {0.0f}, v[16];
  if (!full) {
    std::memcpy(scale_t, g.scales, nc * sizeof(float));
    if (g.bias) std::memcpy(bias_t, g.bias, nc * sizeof(float));
    if (residual) std::memcpy(res_t, residual, nc * sizeof(float));
  }
  const float* scales = full ? g.scales : scale_t;
  const float* bias = full ? g.bias : bias_t;
  const float* res = full ? residual : res_t;
  float* dst = full ? out : v;
  const float32x4_t sa = vdupq_n_f32(g.in_scale);
#pragma GCC unroll 4
  for (int j = 0; j < 4; ++j) {
    float32x4_t x = vmulq_f32(vcvtq_f32_s32(acc[j]), vmulq_f32(sa, vld1q_f32(scales + 4 * j)));
    if (g.bias) x = vaddq_f32(x, vld1q_f32(bias + 4 * j));
    if (residual) x = vaddq_f32(x, vld1q_f32(res + 4 * j));
    // torch.relu: v < 0 ? 0 : v (NaN and -0 pass).
    if (g.relu) x = vreinterpretq_f32_u32(vbicq_u32(vreinterpretq_u32_f32(x), vcltq_f32(x, vdupq_n_f32(0.0f))));
    vst1q_f32(dst + 4 * j, x);
  }
  if (!full) std::memcpy(out, v, nc * sizeof(float));
}

extern const ConvImpl kArmNeonConvF32{no_conv_scratch, run_rows<float>};
extern const ConvImpl kArmNeonConvF16{no_conv_scratch, run_rows<uint16_t>};
extern const ConvImpl kArmNeonConvS8{no_conv_scratch, run_s8};

}  // namespace dvo::kernels::detail

#endif  // __aarch64__
