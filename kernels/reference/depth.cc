// Depth activation of the depth head (sigmoid disparity, as Monodepth2's disp_to_depth):
//   disp = 1/max_depth + (1/min_depth - 1/max_depth) * sigmoid(x),  depth = 1 / disp.
// Evaluated in double per value and rounded once; x of any magnitude gives a depth in
// [min_depth, max_depth] (sigmoid saturates to exactly 0 or 1 without overflow trouble).
#include <cmath>

#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

void sigmoid_disparity_to_depth(const float* x, float* depth, std::size_t n, float min_depth,
                                float max_depth) {
  const double min_disp = 1.0 / static_cast<double>(max_depth);
  const double max_disp = 1.0 / static_cast<double>(min_depth);
  const double range = max_disp - min_disp;
  for (std::size_t i = 0; i < n; ++i) {
    const double v = x[i];
    // Numerically stable logistic: exp of a non-positive argument only.
    const double sig = v >= 0.0 ? 1.0 / (1.0 + std::exp(-v)) : std::exp(v) / (1.0 + std::exp(v));
    depth[i] = static_cast<float>(1.0 / (min_disp + range * sig));
  }
}

}  // namespace dvo::kernels::ref
