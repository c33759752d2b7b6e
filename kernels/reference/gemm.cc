// GEMM: c = alpha * (a * w^T + bias) + (accumulate ? c : 0), rows [m_begin, m_end).
//
// a is [m][k], w is [n][k] (PyTorch Linear layout), so every output element is a dot product of two
// k-contiguous rows. The kernel computes blocks of kMr rows of a against kNr rows of w with
// independent vector accumulators (detail::DotBlock), without packing and without allocation.
// Loop order: a tile of w rows small enough to stay in L2 is swept by every block of a rows.
#include <algorithm>

#include "common.h"
#include "dvo/kernels/reference.h"

namespace dvo::kernels::ref {
namespace {

constexpr int kMr = 4;  // rows of a in one block
constexpr int kNr = 2;  // rows of w (output columns) in one block
// Floats of w kept hot while all row blocks of the range sweep them (128 KiB).
constexpr int kWTileFloats = 32 * 1024;

template <int R, int C>
inline void gemm_block(const GemmArgs& g, int m, int n) {
  const float* x[R];
  const float* y[C];
  for (int r = 0; r < R; ++r) x[r] = g.a + static_cast<std::ptrdiff_t>(m + r) * g.lda;
  for (int c = 0; c < C; ++c) y[c] = g.w + static_cast<std::ptrdiff_t>(n + c) * g.ldw;
  detail::DotBlock<R, C> d;
  d.add(x, y, g.k);
  for (int r = 0; r < R; ++r) {
    float* crow = g.c + static_cast<std::ptrdiff_t>(m + r) * g.ldc;
    for (int c = 0; c < C; ++c) {
      float v = d.result(r, c);
      if (g.bias) v += g.bias[n + c];
      v *= g.alpha;
      if (g.accumulate) v += crow[n + c];
      crow[n + c] = v;
    }
  }
}

template <int R>
inline void gemm_rows(const GemmArgs& g, int m, int n_begin, int n_end) {
  int n = n_begin;
  for (; n + kNr <= n_end; n += kNr) gemm_block<R, kNr>(g, m, n);
  for (; n < n_end; ++n) gemm_block<R, 1>(g, m, n);
}

}  // namespace

void gemm_f32(const GemmArgs& g, int m_begin, int m_end) {
  if (m_end <= m_begin || g.n_cols <= 0) return;
  int tile = g.k > 0 ? kWTileFloats / g.k : g.n_cols;
  tile = std::max(kNr, tile - tile % kNr);
  for (int n0 = 0; n0 < g.n_cols; n0 += tile) {
    const int n1 = std::min(g.n_cols, n0 + tile);
    int m = m_begin;
    for (; m + kMr <= m_end; m += kMr) gemm_rows<kMr>(g, m, n0, n1);
    switch (m_end - m) {
      case 3: gemm_rows<3>(g, m, n0, n1); break;
      case 2: gemm_rows<2>(g, m, n0, n1); break;
      case 1: gemm_rows<1>(g, m, n0, n1); break;
      default: break;
    }
  }
}

}  // namespace dvo::kernels::ref
