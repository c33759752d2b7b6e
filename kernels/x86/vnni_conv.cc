// x86_vnni convolutions of the DPT head (AVX-512F; NHWC input, OHWI weights), fp32 and fp16 weights.
// The same scheme as kernels/x86/avx2_conv.cc, with zmm registers and panels of 32 channels.
//
// Packed layout (docs/KERNELS.md, "Kernel families"): output channels in panels of 32; panel p holds
// channels [32p, 32p + 32) as [ky][kx][ci][32], the last panel zero-padded. fp32: floats; fp16: IEEE
// halves, kept half in memory and widened with vcvtph2ps in the kernel. Bytes:
// ceil(out_c / 32) * 32 * kernel^2 * in_c * (4 | 2), 64-aligned.
//
// On CPUs with AVX-VNNI but no AVX-512 (the family allows them) the same layout is computed by the
// AVX2 kernels (x86_avx2_conv_run in avx2_conv.cc, panel width 32).
//
// No im2col: a tile of up to 14 output pixels x 32 channels keeps 28 zmm accumulators while it runs
// through every valid tap (ky, kx) and every input channel — rank-1 updates straight from the NHWC
// input, the tap's input pixel at in[(oy*s - pad + ky)][(ox*s - pad + kx)][:]. Zero padding: taps
// that fall outside the input are skipped (adding fma(0, w, acc) would give the same bits, since
// the accumulator starts at +0). Pixels of a tile have the same valid taps and a constant input
// stride: the interior of an output row (stride s * in_c), or a border column across rows (stride
// s * in_w * in_c).
// Loops, outer to inner: groups of output rows (~168 pixels; their input rows stay in L2) ->
// panels (the panel's kernel^2 * in_c x 16 weights stay in L2 for the whole group) -> pixel tiles
// -> taps -> input channels. Epilogue per element: v = acc + bias; v += residual; the reference's
// order.
//
// Determinism: one output element is always the FMA chain over its valid taps in (ky, kx) order and
// the input channels in order, from +0, then the epilogue: independent of the tile, the row range
// and the ISA, so any split of the output rows gives the same bits and x86_avx2's convolutions
// (same chain) agree bit for bit.
#include "x86/avx512_intrinsics.h"

#include <algorithm>
#include <cstdint>

#include "dvo/kernels/cpu.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// kernels/x86/avx2_conv.cc
void x86_avx2_conv_run(const PackedConv& w, int panel_width, const ConvIo& io, int oy_begin, int oy_end);

namespace {

constexpr int kNr = 32;  // output channels of a tile (2 zmm)
constexpr int kMr = 14;  // pixels of a tile
constexpr int kGroupPixels = 168;

std::size_t align64(std::size_t n) { return (n + 63) / 64 * 64; }

inline __mmask16 tail_mask(int n) { return n >= 16 ? __mmask16(0xffff) : __mmask16((1u << n) - 1); }  // n in [0, 16]

inline __m512 load16(const float* p) { return _mm512_load_ps(p); }
inline __m512 load16(const uint16_t* p) {
  return _mm512_cvtph_ps(_mm256_load_si256(reinterpret_cast<const __m256i*>(p)));
}

// The geometry of one tile: MR pixels, pixel r's tap (ky0, kx0) input at in0 + r * pix_in.
struct Tile {
  const float* in0;
  std::ptrdiff_t pix_in;
  int ky_n, kx_n;
  float* out0;  // pixel 0, channel 0 of the half-panel
  const float* res0;
  std::ptrdiff_t pix_out;
};

struct Geometry {
  std::ptrdiff_t row_in;  // in_w * in_c
  int in_c, kernel;
  const float* bias;  // at the half-panel's first channel, or null
  int ncols;          // 1..32 valid channels
};

template <int MR, int PS, typename WT>
inline void conv_tile(const Tile& t, const Geometry& g, const WT* __restrict w0) {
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
    float* o = t.out0 + r * t.pix_out;
    __m512 v0 = _mm512_add_ps(c0[r], bias0);
    __m512 v1 = _mm512_add_ps(c1[r], bias1);
    if (t.res0) {
      const float* q = t.res0 + r * t.pix_out;
      v0 = _mm512_add_ps(v0, _mm512_maskz_loadu_ps(m0, q));
      v1 = _mm512_add_ps(v1, _mm512_maskz_loadu_ps(m1, q + 16));
    }
    _mm512_mask_storeu_ps(o, m0, v0);
    _mm512_mask_storeu_ps(o + 16, m1, v1);
  }
}

template <int PS, typename WT, int MR = kMr>
inline void conv_tile_n(int n, const Tile& t, const Geometry& g, const WT* w0) {
  if constexpr (MR > 0) {
    if (n == MR) {
      conv_tile<MR, PS>(t, g, w0);
    } else {
      conv_tile_n<PS, WT, MR - 1>(n, t, g, w0);
    }
  }
}

#include "x86/conv_driver.inc"

std::size_t no_scratch(const PackedConv&, int) { return 0; }

void run_f32(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  if (cpu_features().avx512f) {
    conv_run<kNr, float>(w, io, oy_begin, oy_end);
  } else {
    x86_avx2_conv_run(w, kNr, io, oy_begin, oy_end);
  }
}
void run_f16(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  if (cpu_features().avx512f) {
    conv_run<kNr, uint16_t>(w, io, oy_begin, oy_end);
  } else {
    x86_avx2_conv_run(w, kNr, io, oy_begin, oy_end);
  }
}

}  // namespace

extern const ConvImpl kX86VnniConvF32{conv_bytes<float>, conv_pack<float>, no_scratch, run_f32};
extern const ConvImpl kX86VnniConvF16{conv_bytes<uint16_t>, conv_pack<uint16_t>, no_scratch, run_f16};

}  // namespace dvo::kernels::detail
