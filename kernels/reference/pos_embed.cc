// MAE / CroCo fixed 2-D sin-cos positional embedding (get_2d_sincos_pos_embed), generalised to a
// grid_h x grid_w grid. Token t = (row t / grid_w, column t % grid_w). With q = dim / 4:
//   out[t][          k] = sin(col * w_k)    out[t][    q + k] = cos(col * w_k)
//   out[t][2 q +     k] = sin(row * w_k)    out[t][3 q + k] = cos(row * w_k)
//   w_k = 1 / 10000^(k / q),  k in [0, q).
// (MAE's meshgrid puts the column grid first, hence "emb_h" there encodes the column.)
// Computed in double and rounded once, as numpy does before the model casts to float32.
// dim must be a multiple of 4.
#include <cmath>

#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

void cosine_pos_embed_2d(int dim, int grid_h, int grid_w, float* out) {
  const int q = dim / 4;
  for (int y = 0; y < grid_h; ++y) {
    for (int x = 0; x < grid_w; ++x) {
      float* o = out + (static_cast<std::ptrdiff_t>(y) * grid_w + x) * dim;
      for (int k = 0; k < q; ++k) {
        const double omega = 1.0 / std::pow(10000.0, static_cast<double>(k) / q);
        const double ax = x * omega;
        const double ay = y * omega;
        o[k] = static_cast<float>(std::sin(ax));
        o[q + k] = static_cast<float>(std::cos(ax));
        o[2 * q + k] = static_cast<float>(std::sin(ay));
        o[3 * q + k] = static_cast<float>(std::cos(ay));
      }
    }
  }
}

}  // namespace dvo::kernels::ref
