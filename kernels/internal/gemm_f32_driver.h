// The blocking of the fp32 Linear kernels, shared by x86_avx2, x86_vnni and arm_neon: only the
// micro-tile differs per ISA. Weights are k-major panels of PS columns ([P][k][PS], layouts.h);
// A is read in place. Loops, outer to inner:
//   rows in chunks of Tile::kMc (every panel sweeps the chunk's rows of A, so a panel's weights
//     are streamed once per chunk)
//   panels of PS columns, each in PS / Tile::kNr slices of the tile's width
//   k in blocks of Tile::kKc (one block of a panel slice stays in L1 for all row tiles)
//   row tiles of Tile::tile_rows(lda) rows (a last tile of fewer rows)
// Partial sums between k blocks live in a stack buffer [kMc][kNr]; the tile runs the epilogue
// after the last k block: v = sum; v += bias; v *= alpha; v += c (accumulate), the reference's
// order.
//
// Determinism: a tile computes every output element as the FMA chain acc = fma(a[i], w[i], acc)
// for i = 0..k-1 from acc = 0 (spilling a partial sum to memory and reloading it is exact), then
// the epilogue. Neither depends on the tile, the row range or the panel width, so any split of
// the rows gives the same bits, and families whose tiles keep that chain agree bit for bit.
//
// Tile is the including file's micro-kernel, a struct in its anonymous namespace: every
// instantiation below then has internal linkage and is compiled with that file's ISA flags only.
//   static constexpr int kNr, kMr, kKc, kMc;   tile width and height, k block, rows per chunk
//   template <int MR, int PS> static void tile(const float* a, std::ptrdiff_t lda, const float* b,
//       int kc, float* part, bool first, const Epilogue* epi);
//     MR rows x kNr columns over kc steps of k; b at the block's first k, row stride PS floats;
//     part the tile's partial sums [MR][kNr]; epi null: store partial sums, else finish into c.
//   static int tile_rows(int lda);             rows per tile for this row stride of A (<= kMr)
#pragma once

#include <algorithm>
#include <cstddef>

namespace dvo::kernels::detail::gemm_f32 {

struct Epilogue {
  float* c;           // row 0 of the tile, column 0 of the slice
  std::ptrdiff_t ldc;
  const float* bias;  // column 0 of the slice, or null
  float alpha;
  bool accumulate;
  int ncols;          // 1..kNr valid columns
};

template <class Tile, int PS, int MR = Tile::kMr>
inline void tile_of_rows(int rows, const float* a, std::ptrdiff_t lda, const float* b, int kc, float* part, bool first,
                         const Epilogue* epi) {
  if constexpr (MR > 0) {
    if (rows == MR)
      Tile::template tile<MR, PS>(a, lda, b, kc, part, first, epi);
    else
      tile_of_rows<Tile, PS, MR - 1>(rows, a, lda, b, kc, part, first, epi);
  }
}

// c[m][j] for m in [m_begin, m_end), j in [0, n): linear.h's linear_run on a [P][k][PS] panel set.
template <class Tile, int PS>
void run(const float* packed, int n, int k, const float* bias, const float* a, int lda, float* c, int ldc,
         float alpha, bool accumulate, int m_begin, int m_end) {
  static_assert(PS % Tile::kNr == 0, "a panel is a whole number of tile slices");
  if (m_end <= m_begin || n <= 0) return;
  alignas(64) float part[Tile::kMc * Tile::kNr];
  const int mr = Tile::tile_rows(lda);
  const int panels = (n + PS - 1) / PS;
  for (int i0 = m_begin; i0 < m_end; i0 += Tile::kMc) {
    const int i1 = std::min(m_end, i0 + Tile::kMc);
    for (int p = 0; p < panels; ++p) {
      for (int h = 0; h < PS / Tile::kNr; ++h) {
        const int j0 = p * PS + h * Tile::kNr;
        if (j0 >= n) break;
        const float* bp = packed + std::size_t(p) * PS * k + h * Tile::kNr;
        Epilogue epi{nullptr, ldc, bias ? bias + j0 : nullptr, alpha, accumulate, std::min(Tile::kNr, n - j0)};
        int k0 = 0;
        do {  // at least once: k = 0 (a bias-only layer) still runs the epilogue
          const int kc = std::min(Tile::kKc, k - k0);
          const bool first = k0 == 0, last = k0 + kc >= k;
          for (int r0 = i0; r0 < i1; r0 += mr) {
            epi.c = c + std::ptrdiff_t(r0) * ldc + j0;
            tile_of_rows<Tile, PS>(std::min(mr, i1 - r0), a + std::ptrdiff_t(r0) * lda + k0, lda,
                                   bp + std::ptrdiff_t(k0) * PS, kc, part + (r0 - i0) * Tile::kNr, first,
                                   last ? &epi : nullptr);
          }
          k0 += kc;
        } while (k0 < k);
      }
    }
  }
}

}  // namespace dvo::kernels::detail::gemm_f32
