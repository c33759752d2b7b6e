// x86_avx2 convolutions of the DPT head (NHWC input, OHWI weights), fp32 and fp16 weights.
//
// Packed layout (docs/KERNELS.md, "Kernel families"): output channels in panels of 16; panel p holds
// channels [16p, 16p + 16) as [ky][kx][ci][16] (the 16 channels of one (tap, ci) contiguous), the
// last panel zero-padded. fp32: floats; fp16: IEEE halves, kept half in memory and widened with F16C
// (vcvtph2ps) in the kernel. Bytes: ceil(out_c / 16) * 16 * kernel^2 * in_c * (4 | 2), 64-aligned.
//
// No im2col: a tile of up to 6 output pixels x 16 channels keeps 12 ymm accumulators while it runs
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
// and the ISA, so any split of the output rows gives the same bits and x86_vnni's convolutions
// (same chain) agree bit for bit.
#include <immintrin.h>

#include <algorithm>
#include <cstdint>

#include "internal/impl.h"

namespace dvo::kernels::detail {

// The AVX2 driver over a panel layout of width 16 (this family) or 32 (x86_vnni's layout, on CPUs
// with AVX-VNNI but no AVX-512): kernels/x86/vnni_conv.cc calls it.
void x86_avx2_conv_run(const PackedConv& w, int panel_width, const ConvIo& io, int oy_begin, int oy_end);

namespace {

constexpr int kNr = 16;  // output channels of a tile (2 ymm)
constexpr int kMr = 6;   // pixels of a tile
constexpr int kGroupPixels = 168;

std::size_t align64(std::size_t n) { return (n + 63) / 64 * 64; }

inline __m256i tail_mask(int n) {  // lanes [0, n) set, n in [0, 8]
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
}

inline __m256 load8(const float* p) { return _mm256_load_ps(p); }
inline __m256 load8(const uint16_t* p) { return _mm256_cvtph_ps(_mm_load_si128(reinterpret_cast<const __m128i*>(p))); }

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
  int ncols;          // 1..16 valid channels
};

template <int MR, int PS, typename WT>
inline void conv_tile(const Tile& t, const Geometry& g, const WT* __restrict w0) {
  __m256 c0[MR], c1[MR];
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    c0[r] = _mm256_setzero_ps();
    c1[r] = _mm256_setzero_ps();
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
        const __m256 b0 = load8(b + std::ptrdiff_t(i) * PS);
        const __m256 b1 = load8(b + std::ptrdiff_t(i) * PS + 8);
#pragma GCC unroll 16
        for (int r = 0; r < MR; ++r) {
          const __m256 av = _mm256_broadcast_ss(ar[r] + i);
          c0[r] = _mm256_fmadd_ps(av, b0, c0[r]);
          c1[r] = _mm256_fmadd_ps(av, b1, c1[r]);
        }
      }
    }
  }
  const __m256i m0 = tail_mask(std::min(g.ncols, 8));
  const __m256i m1 = tail_mask(std::max(g.ncols - 8, 0));
  const __m256 bias0 = g.bias ? _mm256_maskload_ps(g.bias, m0) : _mm256_setzero_ps();
  const __m256 bias1 = g.bias ? _mm256_maskload_ps(g.bias + 8, m1) : _mm256_setzero_ps();
#pragma GCC unroll 16
  for (int r = 0; r < MR; ++r) {
    float* o = t.out0 + r * t.pix_out;
    __m256 v0 = _mm256_add_ps(c0[r], bias0);
    __m256 v1 = _mm256_add_ps(c1[r], bias1);
    if (t.res0) {
      const float* q = t.res0 + r * t.pix_out;
      v0 = _mm256_add_ps(v0, _mm256_maskload_ps(q, m0));
      v1 = _mm256_add_ps(v1, _mm256_maskload_ps(q + 8, m1));
    }
    _mm256_maskstore_ps(o, m0, v0);
    _mm256_maskstore_ps(o + 8, m1, v1);
  }
}

template <int PS, typename WT>
inline void conv_tile_n(int n, const Tile& t, const Geometry& g, const WT* w0) {
  switch (n) {
    case 6: conv_tile<6, PS>(t, g, w0); break;
    case 5: conv_tile<5, PS>(t, g, w0); break;
    case 4: conv_tile<4, PS>(t, g, w0); break;
    case 3: conv_tile<3, PS>(t, g, w0); break;
    case 2: conv_tile<2, PS>(t, g, w0); break;
    case 1: conv_tile<1, PS>(t, g, w0); break;
    default: break;
  }
}

#include "x86/conv_driver.inc"

std::size_t no_scratch(const PackedConv&, int) { return 0; }

void run_f32(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  conv_run<kNr, float>(w, io, oy_begin, oy_end);
}
void run_f16(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  conv_run<kNr, uint16_t>(w, io, oy_begin, oy_end);
}

}  // namespace

void x86_avx2_conv_run(const PackedConv& w, int panel_width, const ConvIo& io, int oy_begin, int oy_end) {
  const bool half = w.type == WeightType::kF16;
  if (panel_width == 32) {
    half ? conv_run<32, uint16_t>(w, io, oy_begin, oy_end) : conv_run<32, float>(w, io, oy_begin, oy_end);
  } else {
    half ? conv_run<16, uint16_t>(w, io, oy_begin, oy_end) : conv_run<16, float>(w, io, oy_begin, oy_end);
  }
}

extern const ConvImpl kX86Avx2ConvF32{conv_bytes<float>, conv_pack<float>, no_scratch, run_f32};
extern const ConvImpl kX86Avx2ConvF16{conv_bytes<uint16_t>, conv_pack<uint16_t>, no_scratch, run_f16};

}  // namespace dvo::kernels::detail
