// RoPE-2D as in CroCo (models/pos_embed.py, RoPE2D): each head's channels are split in two halves,
// the first rotated by the token's row, the second by its column; inside a half of size d the pair
// (i, i + d/2) is rotated by angle pos * inv_freq[i] with the rotate-half convention
//   x_i' = x_i cos - x_{i+d/2} sin,   x_{i+d/2}' = x_{i+d/2} cos + x_i sin.
#include <cmath>

#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

// Evaluated in double and rounded once, like the PyTorch reference (models/crocodvo/pos_embed.py
// builds its tables in float64):
//   inv_freq = f0 / base ** (arange(0, D, 2) / D),  D = head_dim / 2 (CroCo itself has f0 = 1)
//   angle = p * inv_freq, cos(angle), sin(angle).
void rope2d_tables(int head_dim, int max_pos, float base, float f0, float* cos_table, float* sin_table) {
  const int d = head_dim / 2;
  const int q = head_dim / 4;
  for (int i = 0; i < q; ++i) {
    const double inv_freq = double(f0) / std::pow(double(base), double(2 * i) / double(d));
    for (int p = 0; p < max_pos; ++p) {
      const double angle = double(p) * inv_freq;
      cos_table[static_cast<std::ptrdiff_t>(p) * q + i] = static_cast<float>(std::cos(angle));
      sin_table[static_cast<std::ptrdiff_t>(p) * q + i] = static_cast<float>(std::sin(angle));
    }
  }
}

namespace {

inline void rotate_half(float* x, int quarter, const float* c, const float* s) {
  float* x1 = x;
  float* x2 = x + quarter;
  for (int i = 0; i < quarter; ++i) {
    const float a = x1[i];
    const float b = x2[i];
    x1[i] = a * c[i] - b * s[i];
    x2[i] = b * c[i] + a * s[i];
  }
}

}  // namespace

void rope2d_f32(const Rope2dArgs& g, int row_begin, int row_end) {
  const int half = g.head_dim / 2;
  const int quarter = g.head_dim / 4;
  if (quarter <= 0) return;
  for (int r = row_begin; r < row_end; ++r) {
    const std::ptrdiff_t py = static_cast<std::ptrdiff_t>(g.pos_y[r]) * quarter;
    const std::ptrdiff_t px = static_cast<std::ptrdiff_t>(g.pos_x[r]) * quarter;
    float* row = g.x + static_cast<std::ptrdiff_t>(r) * g.ld;
    for (int h = 0; h < g.heads; ++h) {
      float* xh = row + static_cast<std::ptrdiff_t>(h) * g.head_dim;
      rotate_half(xh, quarter, g.cos_table + py, g.sin_table + py);
      rotate_half(xh + half, quarter, g.cos_table + px, g.sin_table + px);
    }
  }
}

}  // namespace dvo::kernels::ref
