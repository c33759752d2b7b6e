// 8-bit RGB/BGR image to the patch matrix of the patch-embedding GEMM.
//
// Model pixel (Y, X) = (gy * patch + ky, gx * patch + kx) of patch t = gy * grid_w + gx goes to
// patches[t][(ky * patch + kx) * 3 + c], c in RGB order, value (v - mean[c]) / std[c] with
// v = byte / 255 (float). When the image is not (grid_h * patch) x (grid_w * patch), v is first
// resized bilinearly (align_corners=false, PyTorch's float source positions, detail::bilinear_tap)
// on the [0, 1] values, as F.interpolate(img.float() / 255, size=..., mode="bilinear") would.
#include "common.h"
#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

void patchify_image(const PatchifyArgs& g, int t_begin, int t_end) {
  const int P = g.patch;
  const int model_h = g.grid_h * P;
  const int model_w = g.grid_w * P;
  if (P <= 0 || g.grid_w <= 0 || g.width <= 0 || g.height <= 0) return;
  const bool resize = g.width != model_w || g.height != model_h;
  const float sy = detail::bilinear_scale(g.height, model_h, false);
  const float sx = detail::bilinear_scale(g.width, model_w, false);
  // Byte offset of RGB channel c inside a pixel.
  const int src_c[3] = {g.bgr ? 2 : 0, 1, g.bgr ? 0 : 2};
  const std::ptrdiff_t row_len = static_cast<std::ptrdiff_t>(P) * P * 3;
  for (int t = t_begin; t < t_end; ++t) {
    const int gy = t / g.grid_w;
    const int gx = t % g.grid_w;
    float* dst = g.patches + static_cast<std::ptrdiff_t>(t) * row_len;
    for (int ky = 0; ky < P; ++ky) {
      const int Y = gy * P + ky;
      if (!resize) {
        const uint8_t* src = g.image + static_cast<std::ptrdiff_t>(Y) * g.stride +
                             static_cast<std::ptrdiff_t>(gx) * P * 3;
        for (int kx = 0; kx < P; ++kx) {
          for (int c = 0; c < 3; ++c) {
            const float v = static_cast<float>(src[kx * 3 + src_c[c]]) / 255.0f;
            dst[(ky * P + kx) * 3 + c] = (v - g.mean[c]) / g.std[c];
          }
        }
        continue;
      }
      const detail::LinearTap ty = detail::bilinear_tap(sy, Y, g.height, model_h, false);
      const uint8_t* r0 = g.image + static_cast<std::ptrdiff_t>(ty.i0) * g.stride;
      const uint8_t* r1 = g.image + static_cast<std::ptrdiff_t>(ty.i1) * g.stride;
      for (int kx = 0; kx < P; ++kx) {
        const int X = gx * P + kx;
        const detail::LinearTap tx = detail::bilinear_tap(sx, X, g.width, model_w, false);
        const std::ptrdiff_t o0 = static_cast<std::ptrdiff_t>(tx.i0) * 3;
        const std::ptrdiff_t o1 = static_cast<std::ptrdiff_t>(tx.i1) * 3;
        for (int c = 0; c < 3; ++c) {
          const int sc = src_c[c];
          const float a = static_cast<float>(r0[o0 + sc]) / 255.0f;
          const float b = static_cast<float>(r0[o1 + sc]) / 255.0f;
          const float cc = static_cast<float>(r1[o0 + sc]) / 255.0f;
          const float d = static_cast<float>(r1[o1 + sc]) / 255.0f;
          const float v = (a * tx.w0 + b * tx.w1) * ty.w0 + (cc * tx.w0 + d * tx.w1) * ty.w1;
          dst[(ky * P + kx) * 3 + c] = (v - g.mean[c]) / g.std[c];
        }
      }
    }
  }
}

}  // namespace dvo::kernels::ref
