// The ISA-independent part of the x86 DPT convolutions, shared by avx2_conv.cc and vnni_conv.cc:
// the split of output rows into runs of pixels with the same valid taps, the tiling, and the
// packing. Textually included inside each file's anonymous namespace, after its Tile, Geometry,
// kMr and conv_tile_n<PS> (the ISA's micro-kernel), so that each copy is compiled with its own
// ISA flags. Not a standalone header.
// A run of n pixels with the same valid taps, split into tiles of balanced size <= kMr.
template <int PS, typename WT>
inline void conv_segment(int n, Tile t, std::ptrdiff_t pix_in_step, const Geometry& g, const WT* w0) {
  const int tiles = (n + kMr - 1) / kMr;
  for (int i = 0, done = 0; i < tiles; ++i) {
    const int cnt = (n - done) / (tiles - i);  // balanced: sizes differ by at most one
    conv_tile_n<PS>(cnt, t, g, w0);
    t.in0 += cnt * pix_in_step;
    t.out0 += cnt * t.pix_out;
    if (t.res0) t.res0 += cnt * t.pix_out;
    done += cnt;
  }
}

// Output rows [oy_begin, oy_end) for panel width PS and weight type WT.
template <int PS, typename WT>
void conv_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end) {
  const int k = w.kernel, s = io.stride, pad = io.pad, cin = w.in_c, cout = w.out_c;
  if (oy_end <= oy_begin || io.out_w <= 0 || cout <= 0) return;
  const WT* packed = static_cast<const WT*>(w.weights);
  const std::size_t panel_elems = std::size_t(k) * k * cin * PS;
  // Interior columns [ox_lo, ox_hi): every kx valid.
  const int ox_lo = std::min(io.out_w, (pad + s - 1) / s);
  const int span = io.in_w + pad - k;
  const int ox_hi = std::max(ox_lo, std::min(io.out_w, span >= 0 ? span / s + 1 : 0));
  auto ky_range = [&](int oy, int* ky0, int* ky1) {
    const int iy = oy * s - pad;
    *ky0 = std::max(0, -iy);
    *ky1 = std::max(*ky0, std::min(k, io.in_h - iy));
  };
  auto kx_range = [&](int ox, int* kx0, int* kx1) {
    const int ix = ox * s - pad;
    *kx0 = std::max(0, -ix);
    *kx1 = std::max(*kx0, std::min(k, io.in_w - ix));
  };
  auto in_at = [&](int oy, int ox, int ky0, int kx0) {
    return io.in + (std::ptrdiff_t(oy * s - pad + ky0) * io.in_w + (ox * s - pad + kx0)) * cin;
  };
  const std::ptrdiff_t pix_out_row = std::ptrdiff_t(cout);             // next pixel along a row
  const std::ptrdiff_t pix_out_col = std::ptrdiff_t(io.out_w) * cout;  // next pixel down a column
  const int group_rows = std::max(1, kGroupPixels / io.out_w);
  for (int g0 = oy_begin; g0 < oy_end; g0 += group_rows) {
    const int g1 = std::min(oy_end, g0 + group_rows);
    for (int p = 0; p < (cout + PS - 1) / PS; ++p) {
      for (int h = 0; h < PS / kNr; ++h) {
        const int c0 = p * PS + h * kNr;
        if (c0 >= cout) break;
        const WT* wp = packed + p * panel_elems + h * kNr;
        const Geometry geo{std::ptrdiff_t(io.in_w) * cin, cin, k, w.bias ? w.bias + c0 : nullptr,
                           std::min(kNr, cout - c0)};
        auto out_at = [&](int oy, int ox) { return io.out + (std::ptrdiff_t(oy) * io.out_w + ox) * cout + c0; };
        auto res_at = [&](int oy, int ox) {
          return io.residual ? io.residual + (std::ptrdiff_t(oy) * io.out_w + ox) * cout + c0 : nullptr;
        };
        // Interior of every row: pixels along the row.
        for (int oy = g0; oy < g1 && ox_hi > ox_lo; ++oy) {
          int ky0, ky1;
          ky_range(oy, &ky0, &ky1);
          const Tile t{in_at(oy, ox_lo, ky0, 0), std::ptrdiff_t(s) * cin, ky1 - ky0, k, out_at(oy, ox_lo),
                       res_at(oy, ox_lo), pix_out_row};
          conv_segment<PS>(ox_hi - ox_lo, t, t.pix_in, geo, wp + std::ptrdiff_t(ky0) * k * cin * PS);
        }
        // Border columns: runs of rows with the same valid ky, pixels down the column.
        for (int ox = 0; ox < io.out_w; ++ox) {
          if (ox == ox_lo && ox_hi > ox_lo) ox = ox_hi;
          if (ox >= io.out_w) break;
          int kx0, kx1;
          kx_range(ox, &kx0, &kx1);
          for (int oy = g0; oy < g1;) {
            int ky0, ky1;
            ky_range(oy, &ky0, &ky1);
            int run = 1;
            for (; oy + run < g1; ++run) {
              int a, b;
              ky_range(oy + run, &a, &b);
              if (a != ky0 || b != ky1) break;
            }
            const std::ptrdiff_t step = std::ptrdiff_t(s) * io.in_w * cin;
            const Tile t{in_at(oy, ox, ky0, kx0), step, ky1 - ky0, kx1 - kx0, out_at(oy, ox), res_at(oy, ox),
                         pix_out_col};
            conv_segment<PS>(run, t, step, geo, wp + (std::ptrdiff_t(ky0) * k + kx0) * cin * PS);
            oy += run;
          }
        }
      }
    }
  }
}

// ---- packing and the tables ------------------------------------------------------------------------
template <typename WT>
std::size_t conv_bytes(int out_c, int kernel, int in_c) {
  return align64(std::size_t((out_c + kNr - 1) / kNr) * kNr * kernel * kernel * in_c * sizeof(WT));
}

template <typename WT>
void conv_pack(const void* weights_ohwi, const float* bias, int out_c, int kernel, int in_c, void* out,
               PackedConv* r) {
  const WT* src = static_cast<const WT*>(weights_ohwi);
  WT* dst = static_cast<WT*>(out);
  const std::size_t taps = std::size_t(kernel) * kernel * in_c;  // per output channel, OHWI order
  for (int p = 0; p < (out_c + kNr - 1) / kNr; ++p) {
    WT* panel = dst + std::size_t(p) * taps * kNr;
    for (int j = 0; j < kNr; ++j) {
      const int co = p * kNr + j;
      for (std::size_t t = 0; t < taps; ++t) panel[t * kNr + j] = co < out_c ? src[std::size_t(co) * taps + t] : WT(0);
    }
  }
  r->weights = out;
  r->bias = bias;
}

