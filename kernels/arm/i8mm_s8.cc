// arm_i8mm int8 Linear: smmla (Armv8.6 I8MM), a 2x8 by 8x2 int8 matrix product into a 2x2 int32
// tile: 32 multiply-adds per instruction, twice sdot's 16 (docs/KERNELS.md, "int8").
//
// Packed layout (kArmI8mmS8Layout, internal/layouts.h): 16-column panels, k in blocks of 8, a
// multiple of 2 blocks (16 k) per panel:
//   weights  [P = ceil(n/16)][KB = 2*ceil(k/16)][16 columns][8]  int8, q[p*16 + c][b*8 + i], 0 padded
//   scales   [P*16] float (0 padded), at byte align64(P*KB*128)
// In one k-block, columns 2c and 2c+1 are 16 consecutive bytes: exactly smmla's right operand.
// The left operand is two activation rows' 8 bytes of the same block: the activations are
// quantised by the NEON twin of quantize_row_s8 (neon_s8.cc) and stored four rows at a time in
// that interleave, [quad][KB][4 rows][8] (missing rows of the last quad zero), so the two pairs of
// a block are one 32-byte load.
// Micro-kernel: 4 rows (two pairs) x 16 columns, 16 int32x4 accumulators of 2x2 tiles; per k-block
// two activation vectors, eight weight vectors and 16 smmla, two blocks per loop turn. The int32
// sums are exact (|acc| <= 127*127*k) and the epilogue is arm_dotprod's, so outputs equal the
// reference's bits.
#include <arm_neon.h>

#include <algorithm>
#include <cstring>

#include "arm/neon_s8_common.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {

namespace {

constexpr PanelLayout kLayout = kArmI8mmS8Layout;
constexpr int kPanel = kLayout.nr;
constexpr int kColPairs = kPanel / 2;
constexpr int kMr = 4;
static_assert(kLayout.kb == 8 && kLayout.k_blocks_multiple == 2, "smmla reads 8-byte k-blocks, two per step");
static_assert(kPanel == 16, "the micro-kernel holds 8 column pairs");

int panels(int n) { return ceil_div(n, kPanel); }
int kblocks(int k) { return layout_k_blocks(kLayout, k); }
std::size_t row_bytes(int k) { return align64(std::size_t(kblocks(k)) * 8); }    // one quantised row
std::size_t quad_stride(int k) { return align64(std::size_t(kblocks(k)) * 32); }  // four interleaved rows
int quads(int rows) { return ceil_div(rows, 4); }

std::size_t s8_scratch(const PackedLinear& w, int rows) {
  return std::size_t(quads(rows)) * quad_stride(w.k) + row_bytes(w.k) + align64(std::size_t(rows) * sizeof(float));
}

using Args = ArmS8Args;

// The exact int32 sums of PAIRS row pairs x 16 columns, as 2x2 tiles: out[(pr * 8 + cp) * 4] holds
// rows (2pr, 2pr+1) x columns (2cp, 2cp+1), row-major.
template <int PAIRS>
__attribute__((noinline)) void mm_tile(const Args& r, int row0, int p, int32_t* out) {
  int32x4_t acc[PAIRS * kColPairs];
#pragma GCC unroll 16
  for (int t = 0; t < PAIRS * kColPairs; ++t) acc[t] = vdupq_n_s32(0);
  const int8_t* wp = r.w + std::size_t(p) * r.blocks * kPanel * 8;
  const int8_t* ap = r.qa + std::size_t(row0 / 4) * r.qs;  // row0 is a multiple of 4
  for (int b = 0; b < r.blocks; b += 2) {  // KB is even (the layout's k_blocks_multiple)
#pragma GCC unroll 2
    for (int half = 0; half < 2; ++half) {
      int8x16_t av[PAIRS];
#pragma GCC unroll 2
      for (int pr = 0; pr < PAIRS; ++pr) av[pr] = vld1q_s8(ap + std::size_t(b + half) * 32 + pr * 16);
      const int8_t* wb = wp + std::size_t(b + half) * kPanel * 8;
#pragma GCC unroll 8
      for (int cp = 0; cp < kColPairs; ++cp) {
        const int8x16_t wv = vld1q_s8(wb + 16 * cp);
#pragma GCC unroll 2
        for (int pr = 0; pr < PAIRS; ++pr)
          acc[pr * kColPairs + cp] = vmmlaq_s32(acc[pr * kColPairs + cp], av[pr], wv);
      }
    }
  }
#pragma GCC unroll 16
  for (int t = 0; t < PAIRS * kColPairs; ++t) vst1q_s32(out + 4 * t, acc[t]);
}

// Rows row0 .. row0 + rows - 1 (rows <= 2 * PAIRS) of panel p.
template <int PAIRS>
void tile(const Args& r, int row0, int rows, int p) {
  int32_t sums[PAIRS * kColPairs * 4];
  mm_tile<PAIRS>(r, row0, p, sums);
  for (int v = 0; v < kPanel / 4; ++v) {
    const int j = p * kPanel + v * 4;
    const int valid = std::min(4, r.n - j);
    if (valid <= 0) break;
    for (int i = 0; i < rows; ++i) {
      // Row i of its pair, columns j .. j+3: the matching halves of two adjacent 2x2 tiles.
      const int32_t* t0 = sums + ((i / 2) * kColPairs + 2 * v) * 4 + (i % 2) * 2;
      const int32x4_t row = vcombine_s32(vld1_s32(t0), vld1_s32(t0 + 4));
      arm_s8_epilogue4(row, r.sa[row0 + i], r.scales + j, r.bias ? r.bias + j : nullptr, r.alpha, r.accumulate,
                       r.c + std::size_t(row0 + i) * r.ldc + j, valid);
    }
  }
}

void s8_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
            int m_begin, int m_end, void* scratch) {
  if (m_end <= m_begin || w.n <= 0) return;
  const int rows = m_end - m_begin;
  const int KB = kblocks(w.k);
  const std::size_t qs = quad_stride(w.k);
  int8_t* qa = static_cast<int8_t*>(scratch);
  int8_t* row = qa + std::size_t(quads(rows)) * qs;  // one quantised row, zero padded to KB blocks
  float* sa = reinterpret_cast<float*>(row + row_bytes(w.k));
  if (rows % 4) std::memset(qa + std::size_t(rows / 4) * qs, 0, qs);  // the last quad's missing rows
  for (int i = 0; i < rows; ++i) {
    sa[i] = arm_quantize_row_neon(a + std::size_t(m_begin + i) * lda, w.k, w.act.static_scale, row);
    std::memset(row + w.k, 0, std::size_t(KB) * 8 - w.k);
    int8_t* at = qa + std::size_t(i / 4) * qs + (i % 4) * 8;
    for (int b = 0; b < KB; ++b) std::memcpy(at + std::size_t(b) * 32, row + std::size_t(b) * 8, 8);
  }
  Args r{qa, qs, sa, static_cast<const int8_t*>(w.weights), KB, w.scales, w.bias,
         c + std::size_t(m_begin) * ldc, ldc, alpha, accumulate, w.n};
  const int P = panels(w.n);
  for (int p = 0; p < P; ++p) {
    int m = 0;
    for (; m + kMr <= rows; m += kMr) tile<2>(r, m, kMr, p);
    if (rows - m > 2) tile<2>(r, m, rows - m, p);
    else if (rows - m > 0) tile<1>(r, m, rows - m, p);
  }
}
static_assert(kMr == 4, "s8_run covers row tails up to 3 with one or two pairs");

}  // namespace

extern const LinearImpl kArmI8mmLinearS8{s8_scratch, s8_run};

}  // namespace dvo::kernels::detail
