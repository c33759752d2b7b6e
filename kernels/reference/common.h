// Private helpers shared by the reference kernels (not part of the public interface).
//
// Determinism: every dot product in these kernels goes through DotBlock below, so one output
// element is always computed by the same sequence of float operations, whichever block shape,
// row range or thread computed it. The library is built with -ffp-contract=off so the compiler
// never fuses a*b+c into an FMA in one code path and not in another.
#pragma once

#include <cstddef>

namespace dvo::kernels::ref::detail {

// Number of independent partial sums in one dot product: element i of a segment goes to lane i % 4
// (of the segment's first multiple-of-4 elements); the rest of the segment goes to a sequential
// tail sum. 4 lanes fill one SSE / NEON register, so g++ -O2 (SLP vectoriser) turns each dot into
// vector multiply-adds.
constexpr int kLanes = 4;

// R x C dot products accumulated over one or more segments:
//   result[r][c] = sum over segments of sum_i x[r][i] * y[c][i].
// Usage: DotBlock<R, C> d; d.add(x, y, n) for each segment (pointers already offset); d.result(r, c).
// The summation order of one (r, c) depends only on the segment lengths, never on R or C.
template <int R, int C>
struct DotBlock {
  float lane[R][C][kLanes] = {};
  float tail[R][C] = {};

  inline void add(const float* const* x, const float* const* y, int n) {
    const int n4 = n & ~(kLanes - 1);
    // The block loops are unrolled completely so the accumulators live in registers.
    for (int i = 0; i < n4; i += kLanes) {
#pragma GCC unroll 8
      for (int r = 0; r < R; ++r) {
#pragma GCC unroll 8
        for (int c = 0; c < C; ++c) {
#pragma GCC unroll 4
          for (int l = 0; l < kLanes; ++l) lane[r][c][l] += x[r][i + l] * y[c][i + l];
        }
      }
    }
    for (int i = n4; i < n; ++i) {
#pragma GCC unroll 8
      for (int r = 0; r < R; ++r) {
#pragma GCC unroll 8
        for (int c = 0; c < C; ++c) tail[r][c] += x[r][i] * y[c][i];
      }
    }
  }

  inline float result(int r, int c) const {
    return ((lane[r][c][0] + lane[r][c][1]) + (lane[r][c][2] + lane[r][c][3])) + tail[r][c];
  }
};

// PyTorch's bilinear source index (aten/src/ATen/native/UpSample.h, no antialias), computed in
// float like PyTorch does for float tensors: index i0 and i1 = min(i0 + 1, in - 1), weights
// w0 = 1 - w1 and w1 = src - i0.
struct LinearTap {
  int i0 = 0, i1 = 0;
  float w0 = 1.0f, w1 = 0.0f;
};

inline float bilinear_scale(int in, int out, bool align_corners) {
  if (align_corners) return out > 1 ? static_cast<float>(in - 1) / static_cast<float>(out - 1) : 0.0f;
  return static_cast<float>(in) / static_cast<float>(out);
}

inline LinearTap bilinear_tap(float scale, int dst, int in, int out, bool align_corners) {
  LinearTap t;
  if (in == out) {  // PyTorch copies in this case
    t.i0 = t.i1 = dst;
    return t;
  }
  float src;
  if (align_corners) {
    src = scale * static_cast<float>(dst);
  } else {
    src = scale * (static_cast<float>(dst) + 0.5f) - 0.5f;
    if (src < 0.0f) src = 0.0f;
  }
  int i0 = static_cast<int>(src);  // src >= 0: truncation is floor
  if (i0 > in - 1) i0 = in - 1;
  float w1 = src - static_cast<float>(i0);
  if (w1 < 0.0f) w1 = 0.0f;
  if (w1 > 1.0f) w1 = 1.0f;
  t.i0 = i0;
  t.i1 = i0 < in - 1 ? i0 + 1 : i0;
  t.w1 = w1;
  t.w0 = 1.0f - w1;
  return t;
}

}  // namespace dvo::kernels::ref::detail
