// x86_vnni convolutions of the DPT head (AVX-512F; NHWC input, OHWI weights), fp32, fp16 and int8
// weights: the micro-tile of the shared convolution driver (internal/conv_driver.h; the FMA chain
// per element is x86_avx2's, so both agree bit for bit).
//
// Packed layout: kX86VnniConvF32Layout / kX86VnniConvF16Layout (internal/layouts.h): panels of 32
// output channels as [ky][kx][ci][32]; fp16 widened with vcvtph2ps in the kernel. On CPUs with
// AVX-VNNI but no AVX-512 (the family allows them) the same layout is computed by the AVX2 tile
// (x86_avx2_conv_run in avx2_conv.cc, panel width 32).
//
// Micro-tile: up to 14 output pixels x 32 channels, 28 zmm accumulators.
#include "x86/avx512_intrinsics.h"

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "dvo/kernels/cpu.h"
#include "internal/conv_driver.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// kernels/x86/avx2_conv.cc
void x86_avx2_conv_run(const PackedConv& w, int panel_width, const ConvIo& io, int oy_begin, int oy_end);

namespace {

using conv::Geometry;
using conv::Tile;
using conv::TileS8;

inline __mmask16 tail_mask(int n) { return n >= 16 ? __mmask16(0xffff) : __mmask16((1u << n) - 1); }  // n in [0, 16]

// torch.relu: v < 0 ? 0 : v (NaN and -0 pass).
inline __m512 relu16(__m512 v) {
  return _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(v, _mm512_setzero_ps(), _CMP_NLT_UQ), v);
}

inline __m512 load16(const float* p) { return _mm512_load_ps(p); }
inline __m512 load16(const uint16_t* p) {
  return _mm512_cvtph_ps(_mm256_load_si256(reinterpret_cast<const __m256i*>(p)));
}

// The end of every tile's epilogue for pixel r: + residual, relu, the valid channels stored.
template <typename TileT>
__attribute__((always_inline)) inline void store_pixel(__m512 v0, __m512 v1, const TileT& t, int r, const Geometry& g, __mmask16 m0, __mmask16 m1) {
  float* o = t.out0 + r * t.pix_out;
  if (t.res0) {
    const float* q = t.res0 + r * t.pix_out;
    v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, q));
    v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, q + 16));
  }
  if (g.relu) {
    v0 = relu16(v0);
    v1 = relu16(v1);
  }
  _mm512_mask_storeu_ps(o, m0, v0);
  _mm512_mask_storeu_ps(o + 16, m1, v1);
}

struct VnniConvKernel {
  static constexpr int kNr = 32;  // output channels of a tile (2 zmm)
  static constexpr int kMr = 14;  // pixels of a tile
  static constexpr int kGroupPixels = 168;

  template <int MR, int PS, typename WT>
  static void tile(const Tile& t, const Geometry& g, const WT* __restrict w0) {
    __m512 c0[MR], c1[MR];
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      c0[r] = _mm512_setzero_ps();
      c1[r] = _mm512_setzero_ps();
    }
    const int cin = g.in_c;
    for (int ky = 0; ky < t.ky_n; ++ky) {
      for (int kx = 0; kx < t.kx_n; ++kx) {
        const float* ar[MR];
#pragma GCC unroll 16
        for (int r = 0; r < MR; ++r) ar[r] = t.in0 + r * t.pix_in + ky * g.row_in + std::ptrdiff_t(kx) * cin;
        const WT* b = w0 + (std::ptrdiff_t(ky) * g.kernel + kx) * cin * PS;
#pragma GCC unroll 2
        for (int i = 0; i < cin; ++i) {
          const __m512 b0 = load16(b + std::ptrdiff_t(i) * PS);
          const __m512 b1 = load16(b + std::ptrdiff_t(i) * PS + 16);
#pragma GCC unroll 16
          for (int r = 0; r < MR; ++r) {
            const __m512 av = _mm512_set1_ps(ar[r][i]);
            c0[r] = _mm512_fmadd_ps(av, b0, c0[r]);
            c1[r] = _mm512_fmadd_ps(av, b1, c1[r]);
          }
        }
      }
    }
    const __mmask16 m0 = tail_mask(std::min(g.ncols, 16));
    const __mmask16 m1 = tail_mask(std::max(g.ncols - 16, 0));
    const __m512 bias0 = g.bias ? _mm512_maskz_loadu_ps(m0, g.bias) : _mm512_setzero_ps();
    const __m512 bias1 = g.bias ? _mm512_maskz_loadu_ps(m1, g.bias + 16) : _mm512_setzero_ps();
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      __m512 v0 = _mm512_add_ps(c0[r], bias0);
      __m512 v1 = _mm512_add_ps(c1[r], bias1);
      store_pixel(v0, v1, t, r, g, m0, m1);
    }
  }
};
static_assert(VnniConvKernel::kNr == kX86VnniConvF32Layout.nr && VnniConvKernel::kNr == kX86VnniConvF16Layout.nr,
              "the tile is one panel of the layout");

// int8 (kX86VnniConvS8Layout: panels of 32 channels, [ky][kx][ci / 4][32][4] bytes, then the
// column sums and the scales): vpdpbusd of u8 activations and s8 weights into exact int32 sums.
// The activations come from x86_u8_conv_run (avx2_conv.cc), which quantises the float map a few
// rows at a time as q + 128 with its padding written out: the sums lose 128 * col_sums here. Epilogue: the
// reference's float(acc) * (in_scale * scale) + bias + residual, relu, one IEEE operation at a
// time. Up to 14 pixels x 32 channels: 28 zmm accumulators.
struct VnniConvS8Kernel {
  static constexpr int kNr = 32;
  static constexpr int kMr = 14;
  static constexpr int kGroupPixels = 168;

  template <int MR, int PS, typename WT>
  static void tile(const TileS8& t, const Geometry& g, const WT* __restrict w0) {
    static_assert(std::is_same_v<WT, int8_t> && PS == kNr, "one panel per tile");
    __m512i c0[MR], c1[MR];
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) c0[r] = c1[r] = _mm512_setzero_si512();
    const int groups = g.in_c / 4;
    for (int ky = 0; ky < t.ky_n; ++ky) {
      for (int kx = 0; kx < t.kx_n; ++kx) {
        const int8_t* ar[MR];
#pragma GCC unroll 16
        for (int r = 0; r < MR; ++r) ar[r] = t.in0 + r * t.pix_in + ky * g.row_in + std::ptrdiff_t(kx) * g.in_c;
        const int8_t* b = w0 + (std::ptrdiff_t(ky) * g.kernel + kx) * g.in_c * PS;
        for (int gi = 0; gi < groups; ++gi) {
          const __m512i b0 = _mm512_load_si512(b + std::ptrdiff_t(gi) * PS * 4);
          const __m512i b1 = _mm512_load_si512(b + std::ptrdiff_t(gi) * PS * 4 + 64);
#pragma GCC unroll 16
          for (int r = 0; r < MR; ++r) {
            int32_t a4;
            std::memcpy(&a4, ar[r] + 4 * gi, 4);
            const __m512i av = _mm512_set1_epi32(a4);
            c0[r] = _mm512_dpbusd_epi32(c0[r], av, b0);
            c1[r] = _mm512_dpbusd_epi32(c1[r], av, b1);
          }
        }
      }
    }
    const __mmask16 m0 = tail_mask(std::min(g.ncols, 16));
    const __mmask16 m1 = tail_mask(std::max(g.ncols - 16, 0));
    const __m512i k0 = _mm512_slli_epi32(_mm512_maskz_loadu_epi32(m0, g.col_sums), 7);
    const __m512i k1 = _mm512_slli_epi32(_mm512_maskz_loadu_epi32(m1, g.col_sums + 16), 7);
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      c0[r] = _mm512_sub_epi32(c0[r], k0);
      c1[r] = _mm512_sub_epi32(c1[r], k1);
    }
    const __m512 sa = _mm512_set1_ps(g.in_scale);
    const __m512 s0 = _mm512_mul_ps(sa, _mm512_maskz_loadu_ps(m0, g.scales));
    const __m512 s1 = _mm512_mul_ps(sa, _mm512_maskz_loadu_ps(m1, g.scales + 16));
    const __m512 bias0 = g.bias ? _mm512_maskz_loadu_ps(m0, g.bias) : _mm512_setzero_ps();
    const __m512 bias1 = g.bias ? _mm512_maskz_loadu_ps(m1, g.bias + 16) : _mm512_setzero_ps();
#pragma GCC unroll 16
    for (int r = 0; r < MR; ++r) {
      __m512 v0 = _mm512_mul_ps(_mm512_cvtepi32_ps(c0[r]), s0);
      __m512 v1 = _mm512_mul_ps(_mm512_cvtepi32_ps(c1[r]), s1);
      if (g.bias) {
        v0 = _mm512_add_ps(v0, bias0);
        v1 = _mm512_add_ps(v1, bias1);
      }
      store_pixel(v0, v1, t, r, g, m0, m1);
    }
  }
};
static_assert(VnniConvS8Kernel::kNr == kX86VnniConvS8Layout.nr && kX86VnniConvS8Layout.kb == 4,
              "a tile is one panel of 4-byte channel groups");

void zmm_s8_rows(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end) {
  conv::run<VnniConvS8Kernel, VnniConvS8Kernel::kNr, int8_t>(w, io, oy_begin, oy_end);
}

void run_s8(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch) {
  x86_u8_conv_run(w, io, oy_begin, oy_end, scratch, x86_vnni_s8_use_zmm() ? zmm_s8_rows : x86_avxvnni_conv_s8_rows);
}

template <typename WT>
void run_rows(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  if (cpu_features().avx512f) {
    conv::run<VnniConvKernel, VnniConvKernel::kNr, WT>(w, io, oy_begin, oy_end);
  } else {
    x86_avx2_conv_run(w, VnniConvKernel::kNr, io, oy_begin, oy_end);
  }
}

}  // namespace

extern const ConvImpl kX86VnniConvF32{no_conv_scratch, run_rows<float>};
extern const ConvImpl kX86VnniConvF16{no_conv_scratch, run_rows<uint16_t>};
extern const ConvImpl kX86VnniConvS8{x86_u8_conv_scratch, run_s8};

}  // namespace dvo::kernels::detail
