// Private helpers shared by the reference kernels (not part of the public interface).
//
// Determinism: every dot product in these kernels goes through DotBlock below, so one output
// element is always computed by the same sequence of float operations, whichever block shape,
// row range or thread computed it. The library is built with -ffp-contract=off so the compiler
// never fuses a*b+c into an FMA in one code path and not in another.
#pragma once

#include <cstddef>
#include <cstring>

namespace dvo::kernels::ref::detail {

// Number of independent partial sums in one dot product: element i of a segment's first
// (n & ~3) elements goes to lane i % 4; the rest of the segment goes to a sequential tail sum.
constexpr int kLanes = 4;

// Four float lanes. With GCC/Clang a generic vector (one SSE / NEON register, plain scalar code on
// targets without SIMD); elsewhere a plain array. Both give bit-identical results: the operations
// are lane-wise IEEE float multiplies and adds, never reassociated. (-DDVO_REF_PLAIN_LANES forces
// the array form, to check that claim.)
#if (defined(__GNUC__) || defined(__clang__)) && !defined(DVO_REF_PLAIN_LANES)
typedef float Lanes __attribute__((vector_size(16)));
#else
struct Lanes {
  float v[4];
  float operator[](int i) const { return v[i]; }
};
inline Lanes operator+(const Lanes& a, const Lanes& b) {
  return Lanes{{a.v[0] + b.v[0], a.v[1] + b.v[1], a.v[2] + b.v[2], a.v[3] + b.v[3]}};
}
inline Lanes operator*(const Lanes& a, const Lanes& b) {
  return Lanes{{a.v[0] * b.v[0], a.v[1] * b.v[1], a.v[2] * b.v[2], a.v[3] * b.v[3]}};
}
#endif
inline Lanes lanes_set1(float x) {
  Lanes v;
  const float a[4] = {x, x, x, x};
  std::memcpy(&v, a, sizeof(v));
  return v;
}
inline Lanes lanes_zero() { return lanes_set1(0.0f); }
inline Lanes lanes_load(const float* p) {
  Lanes v;
  std::memcpy(&v, p, sizeof(v));
  return v;
}
inline void lanes_store(float* p, const Lanes& v) { std::memcpy(p, &v, sizeof(v)); }
inline void lanes_fma(Lanes& acc, const Lanes& a, const Lanes& b) { acc = acc + a * b; }
inline float lanes_sum(const Lanes& v) { return (v[0] + v[1]) + (v[2] + v[3]); }

// R x C dot products accumulated over one or more segments:
//   result[r][c] = sum over segments of sum_i x[r][i] * y[c][i].
// Usage: DotBlock<R, C> d; d.add(x, y, n) for each segment (pointers already offset); d.result(r, c).
// The summation order of one (r, c) depends only on its segments, never on R or C: every block
// shape runs the same lane-wise operations, so results are bit-identical across block shapes,
// row ranges and threads. (An R x C block loads R + C vectors for R * C multiply-adds.)
template <int R, int C>
struct DotBlock {
  Lanes lane[R][C];
  float tail[R][C];

  DotBlock() {
    for (int r = 0; r < R; ++r) {
      for (int c = 0; c < C; ++c) {
        lane[r][c] = lanes_zero();
        tail[r][c] = 0.0f;
      }
    }
  }

  inline void add(const float* const* x, const float* const* y, int n) {
    const int n4 = n & ~(kLanes - 1);
    // The block loops are unrolled completely so the accumulators stay in registers.
    for (int i = 0; i < n4; i += kLanes) {
      Lanes xv[R];
      Lanes yv[C];
#pragma GCC unroll 8
      for (int r = 0; r < R; ++r) xv[r] = lanes_load(x[r] + i);
#pragma GCC unroll 8
      for (int c = 0; c < C; ++c) yv[c] = lanes_load(y[c] + i);
#pragma GCC unroll 8
      for (int r = 0; r < R; ++r) {
#pragma GCC unroll 8
        for (int c = 0; c < C; ++c) lanes_fma(lane[r][c], xv[r], yv[c]);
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

  inline float result(int r, int c) const { return lanes_sum(lane[r][c]) + tail[r][c]; }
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
