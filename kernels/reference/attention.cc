// Scaled dot-product attention for one head, one query row at a time.
//
// For each query row: scores s_t = scale * <q, k_t> into scratch (n_keys floats), softmax with the
// row maximum subtracted (exp in float, the normaliser summed in double), p_t = e_t * (1 / sum), then
// out = sum_t p_t v_t accumulated in key order. Nothing larger than one row of scores exists.
// out may alias q (same ld): a row's query is consumed before that row's output is written.
#include <cmath>

#include "common.h"
#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {

void attention_f32(const AttentionArgs& g, int head, int q_begin, int q_end, float* scratch) {
  const int hd = g.head_dim;
  const int nk = g.n_keys;
  if (hd <= 0 || nk <= 0) return;
  const std::ptrdiff_t col = static_cast<std::ptrdiff_t>(head) * hd;
  const float* kbase = g.k + col;
  const float* vbase = g.v + col;
  for (int qi = q_begin; qi < q_end; ++qi) {
    const float* qrow = g.q + static_cast<std::ptrdiff_t>(qi) * g.ldq + col;
    // Scores, four keys at a time (the same dot-product arithmetic as one at a time).
    int t = 0;
    for (; t + 4 <= nk; t += 4) {
      const float* x[1] = {qrow};
      const float* y[4];
      for (int c = 0; c < 4; ++c) y[c] = kbase + static_cast<std::ptrdiff_t>(t + c) * g.ldk;
      detail::DotBlock<1, 4> d;
      d.add(x, y, hd);
      for (int c = 0; c < 4; ++c) scratch[t + c] = d.result(0, c) * g.scale;
    }
    for (; t < nk; ++t) {
      const float* x[1] = {qrow};
      const float* y[1] = {kbase + static_cast<std::ptrdiff_t>(t) * g.ldk};
      detail::DotBlock<1, 1> d;
      d.add(x, y, hd);
      scratch[t] = d.result(0, 0) * g.scale;
    }
    // Softmax.
    float mx = scratch[0];
    for (t = 1; t < nk; ++t) mx = scratch[t] > mx ? scratch[t] : mx;
    double sum = 0.0;
    for (t = 0; t < nk; ++t) {
      const float e = std::exp(scratch[t] - mx);
      scratch[t] = e;
      sum += e;
    }
    const float inv = static_cast<float>(1.0 / sum);
    for (t = 0; t < nk; ++t) scratch[t] *= inv;
    // Weighted sum of the values; out[j] = (((0 + p0 v0j) + p1 v1j) + ...) in key order.
    float* orow = g.out + static_cast<std::ptrdiff_t>(qi) * g.ldo + col;
    for (int j = 0; j < hd; ++j) orow[j] = 0.0f;
    t = 0;
    for (; t + 4 <= nk; t += 4) {
      const float p0 = scratch[t], p1 = scratch[t + 1], p2 = scratch[t + 2], p3 = scratch[t + 3];
      const float* v0 = vbase + static_cast<std::ptrdiff_t>(t) * g.ldv;
      const float* v1 = v0 + g.ldv;
      const float* v2 = v1 + g.ldv;
      const float* v3 = v2 + g.ldv;
      int j = 0;
      const detail::Lanes q0 = detail::lanes_set1(p0), q1 = detail::lanes_set1(p1);
      const detail::Lanes q2 = detail::lanes_set1(p2), q3 = detail::lanes_set1(p3);
      for (; j + 4 <= hd; j += 4) {  // the same per-element operations as the scalar tail
        detail::Lanes o = detail::lanes_load(orow + j);
        o = o + q0 * detail::lanes_load(v0 + j);
        o = o + q1 * detail::lanes_load(v1 + j);
        o = o + q2 * detail::lanes_load(v2 + j);
        o = o + q3 * detail::lanes_load(v3 + j);
        detail::lanes_store(orow + j, o);
      }
      for (; j < hd; ++j) orow[j] = (((orow[j] + p0 * v0[j]) + p1 * v1[j]) + p2 * v2[j]) + p3 * v3[j];
    }
    for (; t < nk; ++t) {
      const float p = scratch[t];
      const float* vr = vbase + static_cast<std::ptrdiff_t>(t) * g.ldv;
      const detail::Lanes pv = detail::lanes_set1(p);
      int j = 0;
      for (; j + 4 <= hd; j += 4) {
        detail::lanes_store(orow + j, detail::lanes_load(orow + j) + pv * detail::lanes_load(vr + j));
      }
      for (; j < hd; ++j) orow[j] += p * vr[j];
    }
  }
}

}  // namespace dvo::kernels::ref
