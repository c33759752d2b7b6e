// arm_dotprod (and arm_i8mm) int8 convolutions of the DPT head: the micro-tile of the shared
// convolution driver (internal/conv_driver.h) over kArmConvS8Layout (16-channel panels,
// [ky][kx][ci / 4][16][4] bytes, then the scales), the layout arm_neon's smull tile reads too.
//
// sdot multiplies signed by signed, so neither a ReLU'd nor a signed map needs an offset: per
// 4-byte input group of a pixel, duplicated into the four lanes, one sdot against each of the
// four weight vectors (4 channels x 4 bytes) adds that group's four products to each channel's
// int32 sum, exactly. Epilogue: arm_conv_s8_epilogue (neon_conv.cc), the reference's float
// expression. Up to 6 pixels x 16 channels, 24 int32x4 accumulators.
#include <arm_neon.h>

#include <cstdint>
#include <cstring>
#include <type_traits>

#include "arm/neon_s8_common.h"
#include "internal/conv_driver.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {
namespace {

using conv::Geometry;
using conv::TileS8;

struct DotprodConvS8Kernel {
  static constexpr int kNr = 16;
  static constexpr int kMr = 6;
  static constexpr int kGroupPixels = 168;

  template <int MR, int PS, typename WT>
  static void tile(const TileS8& t, const Geometry& g, const WT* __restrict w0) {
    static_assert(std::is_same_v<WT, int8_t> && PS == kNr, "one panel per tile");
    int32x4_t acc[MR][4];
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r)
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) acc[r][j] = vdupq_n_s32(0);
    const int groups = g.in_c / 4;
    for (int ky = 0; ky < t.ky_n; ++ky) {
      for (int kx = 0; kx < t.kx_n; ++kx) {
        const int8_t* ar[MR];
#pragma GCC unroll 8
        for (int r = 0; r < MR; ++r) ar[r] = t.in0 + r * t.pix_in + ky * g.row_in + std::ptrdiff_t(kx) * g.in_c;
        const int8_t* b = w0 + (std::ptrdiff_t(ky) * g.kernel + kx) * g.in_c * PS;
        for (int gi = 0; gi < groups; ++gi) {
          int8x16_t wv[4];
#pragma GCC unroll 4
          for (int j = 0; j < 4; ++j) wv[j] = vld1q_s8(b + std::ptrdiff_t(gi) * 64 + 16 * j);
#pragma GCC unroll 8
          for (int r = 0; r < MR; ++r) {
            int32_t a4;
            std::memcpy(&a4, ar[r] + 4 * gi, 4);
            const int8x16_t av = vreinterpretq_s8_s32(vdupq_n_s32(a4));
#pragma GCC unroll 4
            for (int j = 0; j < 4; ++j) acc[r][j] = vdotq_s32(acc[r][j], wv[j], av);
          }
        }
      }
    }
    // The epilogue gets copies: passing acc's address would make GCC keep the accumulators in
    // memory, stored on every turn of the loop above.
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      const int32x4_t sums[4] = {acc[r][0], acc[r][1], acc[r][2], acc[r][3]};
      arm_conv_s8_epilogue(sums, g, t.res0 ? t.res0 + r * t.pix_out : nullptr, t.out0 + r * t.pix_out);
    }
  }
};
static_assert(DotprodConvS8Kernel::kNr == kArmConvS8Layout.nr && kArmConvS8Layout.kb == 4,
              "a tile is one panel of 4-byte channel groups");

void run_s8(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  conv::run<DotprodConvS8Kernel, DotprodConvS8Kernel::kNr, int8_t>(w, io, oy_begin, oy_end);
}

}  // namespace

extern const ConvImpl kArmDotprodConvS8{no_conv_scratch, run_s8};

}  // namespace dvo::kernels::detail
