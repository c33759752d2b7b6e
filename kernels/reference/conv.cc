// NHWC convolutions.
//
// conv2d: for one output pixel and one kernel row ky, the valid taps kx in [kx0, kx1) read the
// contiguous input run in[iy][ix0 .. ix0 + (kx1-kx0))[0..Cin) and the contiguous weight run
// w[co][ky][kx0 .. kx1)[0..Cin) (OHWI), so an output is a sum over ky of dot products of length
// (kx1-kx0)*Cin, accumulated in one detail::DotBlock. Interior pixels go four at a time against two
// output channels (the GEMM block shape); border pixels one at a time. The arithmetic of one output
// element depends only on its valid taps, not on the grouping.
//
// conv_transpose2d: gather form. Output pixel (oy, ox) receives tap (ky, kx) from input pixel
// ((oy-ky)/s, (ox-kx)/s) when both divisions are exact and in range; each tap is a dot product of
// length Cin of in[iy][ix][:] with w[ky][kx][co][:]. Taps are visited in increasing (ky, kx).
#include <algorithm>
#include <cmath>

#include "common.h"
#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

int conv2d_out_size(int in, int kernel, int stride, int pad) {
  const int span = in + 2 * pad - kernel;
  if (span < 0 || stride <= 0) return 0;
  return span / stride + 1;
}

int conv_transpose2d_out_size(int in, int kernel, int stride) {
  if (in <= 0) return 0;
  return (in - 1) * stride + kernel;
}

namespace {

struct ConvGeom {
  int out_w = 0;
  int ky0 = 0, ky1 = 0;  // valid kernel rows for the current output row
  int iy_base = 0;       // oy * stride - pad
};

// R consecutive output pixels starting at ox0 (all with the same valid kx range [kx0, kx1)) against
// C output channels starting at co0.
template <int R, int C>
inline void conv_block(const Conv2dArgs& g, const ConvGeom& geo, int oy, int ox0, int kx0, int kx1,
                       int co0) {
  const int k = g.kernel;
  const std::ptrdiff_t cin = g.in_c;
  const int n = (kx1 - kx0) * g.in_c;
  detail::DotBlock<R, C> d;
  for (int ky = geo.ky0; n > 0 && ky < geo.ky1; ++ky) {
    const int iy = geo.iy_base + ky;
    const float* x[R];
    const float* y[C];
    for (int r = 0; r < R; ++r) {
      const int ix = (ox0 + r) * g.stride - g.pad + kx0;
      x[r] = g.in + (static_cast<std::ptrdiff_t>(iy) * g.in_w + ix) * cin;
    }
    for (int c = 0; c < C; ++c) {
      y[c] = g.w + ((static_cast<std::ptrdiff_t>(co0 + c) * k + ky) * k + kx0) * cin;
    }
    d.add(x, y, n);
  }
  for (int r = 0; r < R; ++r) {
    const std::ptrdiff_t o = (static_cast<std::ptrdiff_t>(oy) * geo.out_w + ox0 + r) * g.out_c + co0;
    for (int c = 0; c < C; ++c) {
      float v = d.result(r, c);
      if (g.bias) v = g.bias[co0 + c] + v;
      if (g.residual) v += g.residual[o + c];
      if (g.relu && v < 0.0f) v = 0.0f;  // torch.relu: NaN and -0 pass
      g.out[o + c] = v;
    }
  }
}

template <int R>
inline void conv_pixels(const Conv2dArgs& g, const ConvGeom& geo, int oy, int ox0, int kx0, int kx1) {
  int co = 0;
  for (; co + 2 <= g.out_c; co += 2) conv_block<R, 2>(g, geo, oy, ox0, kx0, kx1, co);
  for (; co < g.out_c; ++co) conv_block<R, 1>(g, geo, oy, ox0, kx0, kx1, co);
}

inline void kx_range(const Conv2dArgs& g, int ox, int* kx0, int* kx1) {
  const int ix = ox * g.stride - g.pad;
  *kx0 = std::max(0, -ix);
  *kx1 = std::min(g.kernel, g.in_w - ix);
}

}  // namespace

void conv2d_nhwc_f32(const Conv2dArgs& g, int oy_begin, int oy_end) {
  ConvGeom geo;
  geo.out_w = conv2d_out_size(g.in_w, g.kernel, g.stride, g.pad);
  if (geo.out_w <= 0 || g.out_c <= 0) return;
  const int k = g.kernel;
  for (int oy = oy_begin; oy < oy_end; ++oy) {
    geo.iy_base = oy * g.stride - g.pad;
    geo.ky0 = std::max(0, -geo.iy_base);
    geo.ky1 = std::min(k, g.in_h - geo.iy_base);
    int ox = 0;
    while (ox < geo.out_w) {
      int kx0, kx1;
      kx_range(g, ox, &kx0, &kx1);
      if (kx0 == 0 && kx1 == k && ox + 4 <= geo.out_w) {
        int e0, e1;
        kx_range(g, ox + 3, &e0, &e1);
        if (e0 == 0 && e1 == k) {  // all four pixels interior (the valid range is monotone in ox)
          conv_pixels<4>(g, geo, oy, ox, 0, k);
          ox += 4;
          continue;
        }
      }
      if (kx1 > kx0) {
        conv_pixels<1>(g, geo, oy, ox, kx0, kx1);
      } else {  // no valid tap at all (only with pad >= kernel)
        conv_pixels<1>(g, geo, oy, ox, 0, 0);
      }
      ++ox;
    }
  }
}

void conv_transpose2d_nhwc_f32(const ConvTranspose2dArgs& g, int oy_begin, int oy_end) {
  const int out_w = conv_transpose2d_out_size(g.in_w, g.kernel, g.stride);
  if (out_w <= 0 || g.out_c <= 0) return;
  const int k = g.kernel;
  const int s = g.stride;
  const std::ptrdiff_t cin = g.in_c;
  for (int oy = oy_begin; oy < oy_end; ++oy) {
    for (int ox = 0; ox < out_w; ++ox) {
      float* o = g.out + (static_cast<std::ptrdiff_t>(oy) * out_w + ox) * g.out_c;
      int co = 0;
      for (; co < g.out_c; co += 4) {
        const int nc = std::min(4, g.out_c - co);
        detail::DotBlock<1, 4> d4;
        detail::DotBlock<1, 1> d1[3];
        for (int ky = oy % s; ky < k; ky += s) {
          const int iy = (oy - ky) / s;
          if (iy < 0 || iy >= g.in_h) continue;
          for (int kx = ox % s; kx < k; kx += s) {
            const int ix = (ox - kx) / s;
            if (ix < 0 || ix >= g.in_w) continue;
            const float* x[1] = {g.in + (static_cast<std::ptrdiff_t>(iy) * g.in_w + ix) * cin};
            const float* wt = g.w + ((static_cast<std::ptrdiff_t>(ky) * k + kx) * g.out_c + co) * cin;
            if (nc == 4) {
              const float* y[4] = {wt, wt + cin, wt + 2 * cin, wt + 3 * cin};
              d4.add(x, y, g.in_c);
            } else {
              for (int c = 0; c < nc; ++c) {
                const float* y[1] = {wt + c * cin};
                d1[c].add(x, y, g.in_c);
              }
            }
          }
        }
        for (int c = 0; c < nc; ++c) {
          float v = nc == 4 ? d4.result(0, c) : d1[c].result(0, 0);
          if (g.bias) v = g.bias[co + c] + v;
          o[co + c] = v;
        }
      }
    }
  }
}

}  // namespace dvo::kernels::ref
