// Bilinear resize of an NHWC map (F.interpolate(mode="bilinear"), no antialias).
// Source positions and weights follow PyTorch's float computation (detail::bilinear_tap); the
// value is (x00 w0 + x01 w1) h0 + (x10 w0 + x11 w1) h1, with x.. the four neighbours.
#include "common.h"
#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

void resize_bilinear_nhwc_f32(const float* in, int in_h, int in_w, int channels, float* out,
                              int out_h, int out_w, bool align_corners, int oy_begin, int oy_end) {
  if (in_h <= 0 || in_w <= 0 || out_w <= 0 || channels <= 0) return;
  const float sy = detail::bilinear_scale(in_h, out_h, align_corners);
  const float sx = detail::bilinear_scale(in_w, out_w, align_corners);
  const std::ptrdiff_t ch = channels;
  for (int oy = oy_begin; oy < oy_end; ++oy) {
    const detail::LinearTap ty = detail::bilinear_tap(sy, oy, in_h, out_h, align_corners);
    const float* row0 = in + static_cast<std::ptrdiff_t>(ty.i0) * in_w * ch;
    const float* row1 = in + static_cast<std::ptrdiff_t>(ty.i1) * in_w * ch;
    float* orow = out + static_cast<std::ptrdiff_t>(oy) * out_w * ch;
    for (int ox = 0; ox < out_w; ++ox) {
      const detail::LinearTap tx = detail::bilinear_tap(sx, ox, in_w, out_w, align_corners);
      const float* a = row0 + tx.i0 * ch;
      const float* b = row0 + tx.i1 * ch;
      const float* c = row1 + tx.i0 * ch;
      const float* d = row1 + tx.i1 * ch;
      float* o = orow + ox * ch;
      std::ptrdiff_t i = 0;
      if (ch >= 4) {  // four channels at a time, the same per-element operations as the tail
        const detail::Lanes x0 = detail::lanes_set1(tx.w0), x1 = detail::lanes_set1(tx.w1);
        const detail::Lanes y0 = detail::lanes_set1(ty.w0), y1 = detail::lanes_set1(ty.w1);
        for (; i + 4 <= ch; i += 4) {
          const detail::Lanes top = detail::lanes_load(a + i) * x0 + detail::lanes_load(b + i) * x1;
          const detail::Lanes bot = detail::lanes_load(c + i) * x0 + detail::lanes_load(d + i) * x1;
          detail::lanes_store(o + i, top * y0 + bot * y1);
        }
      }
      for (; i < ch; ++i) {
        o[i] = (a[i] * tx.w0 + b[i] * tx.w1) * ty.w0 + (c[i] * tx.w0 + d[i] * tx.w1) * ty.w1;
      }
    }
  }
}

}  // namespace dvo::kernels::ref
