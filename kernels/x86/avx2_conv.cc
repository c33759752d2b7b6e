// x86_avx2 convolutions of the DPT head (NHWC input, OHWI weights), fp32 and fp16 weights: the
// micro-tile of the shared convolution driver (internal/conv_driver.h has the loops, the padding
// and the determinism argument; the FMA chain per element is x86_vnni's, so both agree bit for bit).
//
// Packed layout: kX86Avx2F32Layout / kX86Avx2F16Layout (internal/layouts.h) over the OHWI weights:
// panels of 16 output channels as [ky][kx][ci][16]. fp16 stays half in memory and is widened with
// F16C (vcvtph2ps) in the kernel.
//
// Micro-tile: up to 6 output pixels x 16 channels, 12 ymm accumulators.
#include <immintrin.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "internal/conv_driver.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

// The AVX2 driver over a panel layout of width 16 (this family) or 32 (x86_vnni's layout, on CPUs
// with AVX-VNNI but no AVX-512): kernels/x86/vnni_conv.cc calls it.
void x86_avx2_conv_run(const PackedConv& w, int panel_width, const ConvIo& io, int oy_begin, int oy_end);

namespace {

using conv::Geometry;
using conv::Tile;
using conv::TileS8;

inline __m256i tail_mask(int n) {  // lanes [0, n) set, n in [0, 8]
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
}

// torch.relu: v < 0 ? 0 : v (NaN and -0 pass).
inline __m256 relu8(__m256 v) { return _mm256_andnot_ps(_mm256_cmp_ps(v, _mm256_setzero_ps(), _CMP_LT_OQ), v); }

inline __m256 load8(const float* p) { return _mm256_load_ps(p); }
inline __m256 load8(const uint16_t* p) { return _mm256_cvtph_ps(_mm_load_si128(reinterpret_cast<const __m128i*>(p))); }

// The end of every tile's epilogue for pixel r: + residual, relu, the valid channels stored.
template <typename TileT>
__attribute__((always_inline)) inline void store_pixel(__m256 v0, __m256 v1, const TileT& t, int r, const Geometry& g,
                                                       __m256i m0, __m256i m1) {
  float* o = t.out0 + r * t.pix_out;
  if (t.res0) {
    const float* q = t.res0 + r * t.pix_out;
    v0 = _mm256_add_ps(v0, _mm256_maskload_ps(q, m0));
    v1 = _mm256_add_ps(v1, _mm256_maskload_ps(q + 8, m1));
  }
  if (g.relu) {
    v0 = relu8(v0);
    v1 = relu8(v1);
  }
  _mm256_maskstore_ps(o, m0, v0);
  _mm256_maskstore_ps(o + 8, m1, v1);
}

// The int8 tiles' epilogue for MR pixels x 16 channels of exact int32 sums: the reference's float
// expression float(acc) * (in_scale * scale) + bias + residual, relu, one IEEE operation at a time.
template <int MR>
__attribute__((always_inline)) inline void s8_store(const __m256i* c0, const __m256i* c1, __m256i m0, __m256i m1,
                                                    const TileS8& t, const Geometry& g) {
  const __m256 sa = _mm256_set1_ps(g.in_scale);
  const __m256 s0 = _mm256_mul_ps(sa, _mm256_maskload_ps(g.scales, m0));
  const __m256 s1 = _mm256_mul_ps(sa, _mm256_maskload_ps(g.scales + 8, m1));
  const __m256 bias0 = g.bias ? _mm256_maskload_ps(g.bias, m0) : _mm256_setzero_ps();
  const __m256 bias1 = g.bias ? _mm256_maskload_ps(g.bias + 8, m1) : _mm256_setzero_ps();
#pragma GCC unroll 8
  for (int r = 0; r < MR; ++r) {
    __m256 v0 = _mm256_mul_ps(_mm256_cvtepi32_ps(c0[r]), s0);
    __m256 v1 = _mm256_mul_ps(_mm256_cvtepi32_ps(c1[r]), s1);
    if (g.bias) {
      v0 = _mm256_add_ps(v0, bias0);
      v1 = _mm256_add_ps(v1, bias1);
    }
    store_pixel(v0, v1, t, r, g, m0, m1);
  }
}

struct Avx2ConvKernel {
  static constexpr int kNr = 16;  // output channels of a tile (2 ymm)
  static constexpr int kMr = 6;   // pixels of a tile
  static constexpr int kGroupPixels = 168;

  template <int MR, int PS, typename WT>
  static void tile(const Tile& t, const Geometry& g, const WT* __restrict w0) {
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
      __m256 v0 = _mm256_add_ps(c0[r], bias0);
      __m256 v1 = _mm256_add_ps(c1[r], bias1);
      store_pixel(v0, v1, t, r, g, m0, m1);
    }
  }
};
static_assert(Avx2ConvKernel::kNr == kX86Avx2F32Layout.nr && Avx2ConvKernel::kNr == kX86Avx2F16Layout.nr,
              "the tile is one panel of the layout");

// int8 (kX86Avx2S8Layout over the taps, input channels padded to 4: one 4-byte group of a pixel
// against 16 channels x 4 is 64 bytes of weights, two ymm): vpmaddubsw + vpmaddwd, exact int32
// sums as the int8 Linear (avx2_s8.cc). A signed input uses the sign trick |a| * (sign(a) w);
// an input known to be >= 0 (a ReLU'd map) goes straight into vpmaddubsw as u8 (q <= 127, so a
// pair sum is at most 2 * 127 * 127 and never saturates). Epilogue: the reference's float
// expression float(acc) * (in_scale * scale) + bias + residual, relu, one IEEE operation at a time.
// Up to 4 pixels x 16 channels: 8 ymm accumulators.
struct Avx2ConvS8Kernel {
  static constexpr int kNr = 16;
  static constexpr int kMr = 4;
  static constexpr int kGroupPixels = 168;

  template <int MR, int PS, typename WT>
  static void tile(const TileS8& t, const Geometry& g, const WT* __restrict w0) {
    static_assert(std::is_same_v<WT, int8_t>, "int8 weights");
    if (g.in_nonneg)
      dots<MR, PS, false>(t, g, w0);
    else
      dots<MR, PS, true>(t, g, w0);
  }

  template <int MR, int PS, bool kSigned>
  static void dots(const TileS8& t, const Geometry& g, const int8_t* __restrict w0) {
    static_assert(PS == kNr, "one panel per tile");
    __m256i c0[MR], c1[MR];
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) c0[r] = c1[r] = _mm256_setzero_si256();
    const __m256i ones = _mm256_set1_epi16(1);
    const int groups = g.in_c / 4;
    for (int ky = 0; ky < t.ky_n; ++ky) {
      for (int kx = 0; kx < t.kx_n; ++kx) {
        const int8_t* ar[MR];
#pragma GCC unroll 8
        for (int r = 0; r < MR; ++r) ar[r] = t.in0 + r * t.pix_in + ky * g.row_in + std::ptrdiff_t(kx) * g.in_c;
        const int8_t* b = w0 + (std::ptrdiff_t(ky) * g.kernel + kx) * g.in_c * PS;
        for (int gi = 0; gi < groups; ++gi) {
          const __m256i b0 = _mm256_load_si256(reinterpret_cast<const __m256i*>(b + std::ptrdiff_t(gi) * 64));
          const __m256i b1 = _mm256_load_si256(reinterpret_cast<const __m256i*>(b + std::ptrdiff_t(gi) * 64 + 32));
#pragma GCC unroll 8
          for (int r = 0; r < MR; ++r) {
            int32_t a4;
            std::memcpy(&a4, ar[r] + 4 * gi, 4);
            const __m256i av = _mm256_set1_epi32(a4);
            __m256i p0, p1;
            if constexpr (kSigned) {
              const __m256i aa = _mm256_abs_epi8(av);
              p0 = _mm256_maddubs_epi16(aa, _mm256_sign_epi8(b0, av));
              p1 = _mm256_maddubs_epi16(aa, _mm256_sign_epi8(b1, av));
            } else {
              p0 = _mm256_maddubs_epi16(av, b0);
              p1 = _mm256_maddubs_epi16(av, b1);
            }
            c0[r] = _mm256_add_epi32(c0[r], _mm256_madd_epi16(p0, ones));
            c1[r] = _mm256_add_epi32(c1[r], _mm256_madd_epi16(p1, ones));
          }
        }
      }
    }
    const __m256i m0 = tail_mask(std::min(g.ncols, 8));
    const __m256i m1 = tail_mask(std::max(g.ncols - 8, 0));
    s8_store<MR>(c0, c1, m0, m1, t, g);
  }
};
static_assert(Avx2ConvS8Kernel::kNr == kX86Avx2S8Layout.nr && kX86Avx2S8Layout.kb == 4,
              "a tile is one panel of 4-byte channel groups");

// x86_vnni's int8 tile on CPUs with AVX-VNNI and no AVX-512 (VEX vpdpbusd, ymm), over
// kX86VnniConvS8Layout: a slice of 16 of the panel's 32 channels, up to 6 pixels, 12 ymm
// accumulators. The activations are u8, q + 128 (x86_u8_conv_run), so the sums lose 128 *
// col_sums. Epilogue: s8_store.
struct AvxVnniConvS8Kernel {
  static constexpr int kNr = 16;
  static constexpr int kMr = 6;
  static constexpr int kGroupPixels = 168;

  template <int MR, int PS, typename WT>
  __attribute__((target("avxvnni"))) static void tile(const TileS8& t, const Geometry& g, const WT* __restrict w0) {
    static_assert(std::is_same_v<WT, int8_t> && PS == kX86VnniConvS8Layout.nr, "x86_vnni's int8 panels");
    __m256i c0[MR], c1[MR];
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) c0[r] = c1[r] = _mm256_setzero_si256();
    const int groups = g.in_c / 4;
    for (int ky = 0; ky < t.ky_n; ++ky) {
      for (int kx = 0; kx < t.kx_n; ++kx) {
        const int8_t* ar[MR];
#pragma GCC unroll 8
        for (int r = 0; r < MR; ++r) ar[r] = t.in0 + r * t.pix_in + ky * g.row_in + std::ptrdiff_t(kx) * g.in_c;
        const int8_t* b = w0 + (std::ptrdiff_t(ky) * g.kernel + kx) * g.in_c * PS;
        for (int gi = 0; gi < groups; ++gi) {
          const __m256i b0 = _mm256_load_si256(reinterpret_cast<const __m256i*>(b + std::ptrdiff_t(gi) * PS * 4));
          const __m256i b1 = _mm256_load_si256(reinterpret_cast<const __m256i*>(b + std::ptrdiff_t(gi) * PS * 4 + 32));
#pragma GCC unroll 8
          for (int r = 0; r < MR; ++r) {
            int32_t a4;
            std::memcpy(&a4, ar[r] + 4 * gi, 4);
            const __m256i av = _mm256_set1_epi32(a4);
            c0[r] = _mm256_dpbusd_avx_epi32(c0[r], av, b0);
            c1[r] = _mm256_dpbusd_avx_epi32(c1[r], av, b1);
          }
        }
      }
    }
    const __m256i m0 = tail_mask(std::min(g.ncols, 8));
    const __m256i m1 = tail_mask(std::max(g.ncols - 8, 0));
    const __m256i k0 = _mm256_slli_epi32(_mm256_maskload_epi32(g.col_sums, m0), 7);
    const __m256i k1 = _mm256_slli_epi32(_mm256_maskload_epi32(g.col_sums + 8, m1), 7);
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      c0[r] = _mm256_sub_epi32(c0[r], k0);
      c1[r] = _mm256_sub_epi32(c1[r], k1);
    }
    s8_store<MR>(c0, c1, m0, m1, t, g);
  }
};

// Rows of input a signed map's chunk holds: 2 * kernel + 2 (stride 1: 6 output rows of a 3x3
// convolution per 8 rows copied).
int u8_chunk_rows(int kernel) { return 2 * kernel + 2; }

// n bytes q -> q + 128 in place (as u8: q ^ 0x80).
void add_offset(uint8_t* q, std::size_t n) {
  const __m256i flip = _mm256_set1_epi8(char(0x80));
  std::size_t i = 0;
  for (; i + 32 <= n; i += 32)
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(q + i),
                        _mm256_xor_si256(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(q + i)), flip));
  for (; i < n; ++i) q[i] ^= 0x80u;
}

void run_f32(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  conv::run<Avx2ConvKernel, 16, float>(w, io, oy_begin, oy_end);
}
void run_s8(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  conv::run<Avx2ConvS8Kernel, 16, int8_t>(w, io, oy_begin, oy_end);
}
void run_f16(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  conv::run<Avx2ConvKernel, 16, uint16_t>(w, io, oy_begin, oy_end);
}

}  // namespace

void x86_avx2_conv_run(const PackedConv& w, int panel_width, const ConvIo& io, int oy_begin, int oy_end) {
  const bool half = w.type == WeightType::kF16;
  if (panel_width == 32) {
    half ? conv::run<Avx2ConvKernel, 32, uint16_t>(w, io, oy_begin, oy_end)
         : conv::run<Avx2ConvKernel, 32, float>(w, io, oy_begin, oy_end);
  } else {
    half ? conv::run<Avx2ConvKernel, 16, uint16_t>(w, io, oy_begin, oy_end)
         : conv::run<Avx2ConvKernel, 16, float>(w, io, oy_begin, oy_end);
  }
}

std::size_t x86_u8_conv_scratch(const PackedConv& w, int in_w) {
  return align64(std::size_t(u8_chunk_rows(w.kernel)) * (std::size_t(std::max(in_w, 0)) + 2 * w.kernel) * w.in_c_pad);
}

void x86_u8_conv_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch,
                     U8ConvRowsFn rows) {
  const int k = w.kernel, s = io.stride, p = io.pad;
  const std::size_t c = std::size_t(w.in_c_pad), row_bytes = std::size_t(io.in_w + 2 * p) * c;
  const int chunk = (u8_chunk_rows(k) - k) / s + 1;  // output rows per chunk
  uint8_t* buf = static_cast<uint8_t*>(scratch);
  for (int oy = oy_begin; oy < oy_end; oy += chunk) {
    const int n_out = std::min(chunk, oy_end - oy), n_in = (n_out - 1) * s + k;
    for (int r = 0; r < n_in; ++r) {
      uint8_t* dst = buf + std::size_t(r) * row_bytes;
      const int iy = oy * s - p + r;
      if (iy < 0 || iy >= io.in_h) {
        std::memset(dst, 0x80, row_bytes);
        continue;
      }
      // The row quantised as quantize_conv_input quantises the map (relu first when in_nonneg).
      uint8_t* q = dst + p * c;
      x86_avx2_quantize_input(io.in + std::size_t(iy) * io.in_w * w.in_c, 0, std::size_t(io.in_w), w.in_c, w.in_c_pad,
                              io.in_inv, io.in_nonneg, reinterpret_cast<int8_t*>(q));
      add_offset(q, std::size_t(io.in_w) * c);
      std::memset(dst, 0x80, p * c);
      std::memset(dst + (p + io.in_w) * c, 0x80, p * c);
    }
    ConvIo sub = io;
    sub.in_q = reinterpret_cast<const int8_t*>(buf);
    sub.in_h = n_in;
    sub.in_w = io.in_w + 2 * p;
    sub.pad = 0;
    const std::size_t first = std::size_t(oy) * io.out_w * w.out_c;
    sub.out = io.out + first;
    sub.residual = io.residual ? io.residual + first : nullptr;
    sub.out_h = n_out;
    rows(w, sub, 0, n_out);
  }
}

void x86_avxvnni_conv_s8_rows(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end) {
  conv::run<AvxVnniConvS8Kernel, kX86VnniConvS8Layout.nr, int8_t>(w, io, oy_begin, oy_end);
}

extern const ConvImpl kX86Avx2ConvF32{no_conv_scratch, run_f32};
extern const ConvImpl kX86Avx2ConvF16{no_conv_scratch, run_f16};
extern const ConvImpl kX86Avx2ConvS8{no_conv_scratch, run_s8};

}  // namespace dvo::kernels::detail
