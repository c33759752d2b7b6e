// The ISA-independent part of the DPT convolutions (NHWC input, OHWI weights packed k-major in
// panels of PS output channels, layouts.h), shared by x86_avx2, x86_vnni and arm_neon: the split
// of output rows into runs of pixels with the same valid taps, and the tiling. Only the micro-tile
// differs per ISA.
//
// No im2col: a tile of up to kMr output pixels x kNr channels keeps its accumulators in registers
// while it runs through every valid tap (ky, kx) and every input channel — rank-1 updates straight
// from the NHWC input, the tap's input pixel at in[(oy*s - pad + ky)][(ox*s - pad + kx)][:]. Zero
// padding: taps that fall outside the input are skipped (adding fma(0, w, acc) would give the same
// bits, since the accumulator starts at +0). Pixels of a tile have the same valid taps and a
// constant input stride: the interior of an output row (stride s * in_c), or a border column
// across rows (stride s * in_w * in_c).
// Loops, outer to inner: groups of output rows (~kGroupPixels pixels; their input rows stay in
// L2) -> panels (a panel's kernel^2 * in_c x PS weights stay in L2 for the whole group) -> pixel
// tiles -> taps -> input channels. Epilogue per element: v = acc + bias; v += residual;
// v = max(v, 0) when relu; the reference's order (int8: v = float(acc) * (in_scale * scale) first).
//
// Determinism: one output element is always the FMA chain over its valid taps in (ky, kx) order
// and the input channels in order, from +0, then the epilogue: independent of the tile, the row
// range and the ISA, so any split of the output rows gives the same bits and the families agree.
//
// Kernel is the including file's micro-kernel, a struct in its anonymous namespace (so every
// instantiation has internal linkage and that file's ISA flags):
//   static constexpr int kNr, kMr, kGroupPixels;
//   template <int MR, int PS, typename WT> static void tile(const TileOf<In>&, const Geometry&, const WT* w0);
//     MR pixels x kNr channels; w0 at the tile's first valid tap of the panel slice.
// Float weights (WT float or half bits) read the float input map; int8 weights read the quantised
// one (ConvIo::in_q), In = int8_t. Either way a pixel holds w.in_c_pad channels.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <type_traits>

#include "dvo/kernels/linear.h"

namespace dvo::kernels::detail::conv {

// The geometry of one tile: MR pixels, pixel r's first valid tap (ky0, kx0) input at in0 + r * pix_in.
template <typename In>
struct TileOf {
  const In* in0;
  std::ptrdiff_t pix_in;
  int ky_n, kx_n;
  float* out0;  // pixel 0, channel 0 of the panel slice
  const float* res0;
  std::ptrdiff_t pix_out;
};
using Tile = TileOf<float>;
using TileS8 = TileOf<int8_t>;

struct Geometry {
  std::ptrdiff_t row_in;  // in_w * in_c
  int in_c, kernel;       // in_c: channels per input pixel (the padded count for int8)
  const float* bias;      // at the slice's first channel, or null
  int ncols;              // 1..kNr valid channels
  bool relu;              // max(v, 0) last
  const float* scales;    // int8: the slice's weight scales
  float in_scale;         // int8: the input map's scale
  bool in_nonneg;         // int8: every input q >= 0
  const int32_t* col_sums;  // int8: the slice's column sums, in layouts that have them
};

// The input map a weight type reads.
template <typename WT>
using InputOf = std::conditional_t<std::is_same_v<WT, int8_t>, int8_t, float>;
template <typename WT>
static const InputOf<WT>* input_map(const ConvIo& io) {
  if constexpr (std::is_same_v<WT, int8_t>)
    return io.in_q;
  else
    return io.in;
}

template <class Kernel, int PS, typename WT, int MR = Kernel::kMr>
inline void tile_of_pixels(int n, const TileOf<InputOf<WT>>& t, const Geometry& g, const WT* w0) {
  if constexpr (MR > 0) {
    if (n == MR)
      Kernel::template tile<MR, PS>(t, g, w0);
    else
      tile_of_pixels<Kernel, PS, WT, MR - 1>(n, t, g, w0);
  }
}

// A run of n pixels with the same valid taps, split into tiles of balanced size <= kMr.
template <class Kernel, int PS, typename WT>
inline void segment(int n, TileOf<InputOf<WT>> t, std::ptrdiff_t pix_in_step, const Geometry& g, const WT* w0) {
  const int tiles = (n + Kernel::kMr - 1) / Kernel::kMr;
  for (int i = 0, done = 0; i < tiles; ++i) {
    const int cnt = (n - done) / (tiles - i);  // balanced: sizes differ by at most one
    tile_of_pixels<Kernel, PS>(cnt, t, g, w0);
    t.in0 += cnt * pix_in_step;
    t.out0 += cnt * t.pix_out;
    if (t.res0) t.res0 += cnt * t.pix_out;
    done += cnt;
  }
}

// The valid taps of output row oy (ky) or column ox (kx): [first, last).
static inline void valid_taps(int o, int stride, int pad, int kernel, int in_size, int* first, int* last) {
  const int i = o * stride - pad;
  *first = std::max(0, -i);
  *last = std::max(*first, std::min(kernel, in_size - i));
}

// Output rows [oy_begin, oy_end) for panel width PS and weight type WT (float, half bits or int8).
template <class Kernel, int PS, typename WT>
void run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end) {
  static_assert(PS % Kernel::kNr == 0, "a panel is a whole number of tile slices");
  using In = InputOf<WT>;
  using TileT = TileOf<In>;
  const In* in_map = input_map<WT>(io);
  const int k = w.kernel, s = io.stride, pad = io.pad, cin = w.in_c_pad, cout = w.out_c;
  if (oy_end <= oy_begin || io.out_w <= 0 || cout <= 0) return;
  const WT* packed = static_cast<const WT*>(w.weights);
  const std::size_t panel_elems = std::size_t(k) * k * cin * PS;
  // Interior columns [ox_lo, ox_hi): every kx valid.
  const int ox_lo = std::min(io.out_w, (pad + s - 1) / s);
  const int span = io.in_w + pad - k;
  const int ox_hi = std::max(ox_lo, std::min(io.out_w, span >= 0 ? span / s + 1 : 0));
  auto in_at = [&](int oy, int ox, int ky0, int kx0) {
    return in_map + (std::ptrdiff_t(oy * s - pad + ky0) * io.in_w + (ox * s - pad + kx0)) * cin;
  };
  const std::ptrdiff_t pix_out_row = std::ptrdiff_t(cout);             // next pixel along a row
  const std::ptrdiff_t pix_out_col = std::ptrdiff_t(io.out_w) * cout;  // next pixel down a column
  const int group_rows = std::max(1, Kernel::kGroupPixels / io.out_w);
  for (int g0 = oy_begin; g0 < oy_end; g0 += group_rows) {
    const int g1 = std::min(oy_end, g0 + group_rows);
    for (int p = 0; p < (cout + PS - 1) / PS; ++p) {
      for (int h = 0; h < PS / Kernel::kNr; ++h) {
        const int c0 = p * PS + h * Kernel::kNr;
        if (c0 >= cout) break;
        // int8 layouts interleave 4-byte input-channel groups (kb = 4): a slice of kNr channels
        // starts kNr groups' bytes into the panel.
        const WT* wp = packed + p * panel_elems + h * Kernel::kNr * (std::is_same_v<WT, int8_t> ? 4 : 1);
        const Geometry geo{std::ptrdiff_t(io.in_w) * cin, cin, k, w.bias ? w.bias + c0 : nullptr,
                           std::min(Kernel::kNr, cout - c0), io.relu, w.scales ? w.scales + c0 : nullptr,
                           io.in_scale, io.in_nonneg, w.col_sums ? w.col_sums + c0 : nullptr};
        auto out_at = [&](int oy, int ox) { return io.out + (std::ptrdiff_t(oy) * io.out_w + ox) * cout + c0; };
        auto res_at = [&](int oy, int ox) {
          return io.residual ? io.residual + (std::ptrdiff_t(oy) * io.out_w + ox) * cout + c0 : nullptr;
        };
        // Interior of every row: pixels along the row.
        for (int oy = g0; oy < g1 && ox_hi > ox_lo; ++oy) {
          int ky0, ky1;
          valid_taps(oy, s, pad, k, io.in_h, &ky0, &ky1);
          const TileT t{in_at(oy, ox_lo, ky0, 0), std::ptrdiff_t(s) * cin, ky1 - ky0, k, out_at(oy, ox_lo),
                        res_at(oy, ox_lo), pix_out_row};
          segment<Kernel, PS>(ox_hi - ox_lo, t, t.pix_in, geo, wp + std::ptrdiff_t(ky0) * k * cin * PS);
        }
        // Border columns: runs of rows with the same valid ky, pixels down the column.
        for (int ox = 0; ox < io.out_w; ++ox) {
          if (ox == ox_lo && ox_hi > ox_lo) ox = ox_hi;
          if (ox >= io.out_w) break;
          int kx0, kx1;
          valid_taps(ox, s, pad, k, io.in_w, &kx0, &kx1);
          for (int oy = g0; oy < g1;) {
            int ky0, ky1;
            valid_taps(oy, s, pad, k, io.in_h, &ky0, &ky1);
            int run = 1;
            for (; oy + run < g1; ++run) {
              int a, b;
              valid_taps(oy + run, s, pad, k, io.in_h, &a, &b);
              if (a != ky0 || b != ky1) break;
            }
            const std::ptrdiff_t step = std::ptrdiff_t(s) * io.in_w * cin;
            const TileT t{in_at(oy, ox, ky0, kx0), step, ky1 - ky0, kx1 - kx0, out_at(oy, ox), res_at(oy, ox),
                          pix_out_col};
            segment<Kernel, PS>(run, t, step, geo, wp + (std::ptrdiff_t(ky0) * k + kx0) * cin * PS);
            oy += run;
          }
        }
      }
    }
  }
}

}  // namespace dvo::kernels::detail::conv
