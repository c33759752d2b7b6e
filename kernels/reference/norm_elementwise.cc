// LayerNorm and the element-wise ops (GELU, ReLU, add).
#include <cmath>

#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

// Two passes over each row in double: the mean, then the mean of the squared deviations (biased
// variance, as torch.nn.LayerNorm). The normalisation itself is also evaluated in double and
// rounded once, so a row with a large offset and a small spread loses no precision. gamma or beta
// may be null (scale 1, shift 0). y may alias x (same ld): a row is read completely before it is
// written.
void layer_norm_f32(const float* x, int ldx, const float* gamma, const float* beta, float eps,
                    float* y, int ldy, int dim, int row_begin, int row_end) {
  if (dim <= 0) return;
  for (int r = row_begin; r < row_end; ++r) {
    const float* xr = x + static_cast<std::ptrdiff_t>(r) * ldx;
    float* yr = y + static_cast<std::ptrdiff_t>(r) * ldy;
    // Four partial sums in a fixed order: independent add chains, deterministic result.
    double s[4] = {0.0, 0.0, 0.0, 0.0};
    int i = 0;
    for (; i + 4 <= dim; i += 4) {
      for (int l = 0; l < 4; ++l) s[l] += xr[i + l];
    }
    for (; i < dim; ++i) s[0] += xr[i];
    const double mean = ((s[0] + s[1]) + (s[2] + s[3])) / dim;
    double q[4] = {0.0, 0.0, 0.0, 0.0};
    i = 0;
    for (; i + 4 <= dim; i += 4) {
      for (int l = 0; l < 4; ++l) {
        const double d = xr[i + l] - mean;
        q[l] += d * d;
      }
    }
    for (; i < dim; ++i) {
      const double d = xr[i] - mean;
      q[0] += d * d;
    }
    const double var = ((q[0] + q[1]) + (q[2] + q[3])) / dim;
    const double rstd = 1.0 / std::sqrt(var + static_cast<double>(eps));
    for (int j = 0; j < dim; ++j) {
      double v = (xr[j] - mean) * rstd;
      if (gamma) v *= gamma[j];
      if (beta) v += beta[j];
      yr[j] = static_cast<float>(v);
    }
  }
}

void gelu_f32(float* x, std::size_t n) {
  // As PyTorch's float kernel: x * 0.5 * (1 + erf(x * M_SQRT1_2)), in float.
  const float kSqrt1_2 = 0.70710678118654752440f;
  for (std::size_t i = 0; i < n; ++i) {
    const float v = x[i];
    x[i] = v * 0.5f * (1.0f + std::erf(v * kSqrt1_2));
  }
}

// NaN passes through as in torch.relu.
void relu_f32(float* x, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) x[i] = x[i] < 0.0f ? 0.0f : x[i];
}

void relu_copy_f32(const float* x, float* y, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) y[i] = x[i] < 0.0f ? 0.0f : x[i];
}

void add_f32(const float* x, float* y, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) y[i] += x[i];
}

}  // namespace dvo::kernels::ref
