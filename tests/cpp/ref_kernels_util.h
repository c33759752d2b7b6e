// Helpers of the reference-kernel tests (test_ref_*.cc: the kernels of
// kernels/include/dvo/kernels/reference.h against naive double-precision implementations written
// from the definitions, docs/KERNELS.md): random inputs, bit and tolerance comparisons, and
// PyTorch's bilinear source taps (resize, patchify).
//
// Tolerance: |got - ref| <= 1e-5 * max(1, |ref|), i.e. relative 1e-5, absolute 1e-5 near zero.
// Inputs are O(1), so float32 accumulation over the sizes used here stays well inside that
// (a dot product of length 100 in float has an error of a few 1e-7 of its magnitude).
// Row-range tests: pieces of a range give results bit-identical to one call on the whole range,
// and outputs outside the range (and padding columns) keep a sentinel bit pattern.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "dvo/kernels/reference.h"

namespace ref = dvo::kernels::ref;

namespace dvo_ref_test {

inline constexpr double kTol = 1e-5;
inline constexpr float kSentinel = -7777.25f;

inline std::vector<float> random_vec(std::size_t n, std::mt19937& rng, float lo = -1.0f, float hi = 1.0f) {
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (auto& x : v) x = u(rng);
  return v;
}

inline bool same_bits(float a, float b) { return std::memcmp(&a, &b, sizeof(float)) == 0; }

inline bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

// got[i] vs ref[i], i in [0, n): reports the first few failures.
inline ::testing::AssertionResult all_close(const std::vector<float>& got, const std::vector<double>& ref,
                                            double tol = kTol) {
  if (got.size() != ref.size()) {
    return ::testing::AssertionFailure() << "size " << got.size() << " != " << ref.size();
  }
  int bad = 0;
  double worst = 0.0;
  std::string msg;
  for (std::size_t i = 0; i < got.size(); ++i) {
    const double err = std::fabs(static_cast<double>(got[i]) - ref[i]);
    const double lim = tol * std::max(1.0, std::fabs(ref[i]));
    const double rel = err / std::max(1.0, std::fabs(ref[i]));
    if (!(err <= lim)) {  // also catches NaN
      if (bad < 5) {
        msg += "\n  [" + std::to_string(i) + "] got " + std::to_string(got[i]) + " want " +
               std::to_string(ref[i]);
      }
      ++bad;
    }
    if (rel > worst || std::isnan(rel)) worst = rel;
  }
  if (bad) {
    return ::testing::AssertionFailure() << bad << " of " << got.size() << " values off (worst scaled error "
                                         << worst << ")" << msg;
  }
  return ::testing::AssertionSuccess();
}

// ---- naive references ----------------------------------------------------------------------------

// PyTorch's float source index for bilinear interpolation (UpSample.h: area_pixel_compute_scale,
// area_pixel_compute_source_index, guard_index_and_lambda), written out from its definition.
struct Tap {
  int i0, i1;
  double l0, l1;
};
inline Tap torch_linear_tap(int dst, int in, int out, bool align_corners) {
  if (in == out) return {dst, dst, 1.0, 0.0};
  float scale;
  if (align_corners) {
    scale = out > 1 ? float(in - 1) / float(out - 1) : 0.0f;
  } else {
    scale = float(in) / float(out);
  }
  float src = align_corners ? scale * float(dst) : scale * (float(dst) + 0.5f) - 0.5f;
  if (src < 0.0f) src = 0.0f;
  int i0 = std::min(static_cast<int>(std::floor(src)), in - 1);
  float l1 = std::min(std::max(src - float(i0), 0.0f), 1.0f);
  int i1 = i0 + (i0 < in - 1 ? 1 : 0);
  return {i0, i1, 1.0 - double(l1), double(l1)};
}

}  // namespace dvo_ref_test
