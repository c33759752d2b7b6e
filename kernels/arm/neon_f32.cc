// arm_neon fp32 Linear (NEON FMA, aarch64; arm_dotprod uses the same table).
//
// Packed layout (docs/KERNELS.md, "Kernel families"): the n output columns in panels of 16; panel p
// holds columns [16p, 16p + 16) as k rows of 16 floats ([k][16]), the last panel zero-padded.
// Bytes: ceil(n / 16) * 16 * k * 4 (a multiple of 64).
//
// Micro-kernel: 4 rows x 16 columns, 16 float32x4 accumulators. A is read in place: one q register
// holds 4 consecutive k of one row, and fmla-by-element (vfmaq_laneq_f32) applies each lane to the
// 4 weight registers of that k — per 4 k: 4 A loads + 16 weight loads for 64 FMAs (24 registers in
// use). A k tail (k % 4) runs with the a value duplicated (vld1q_dup_f32): the same fused
// multiply-add. Loops, outer to inner:
//   rows in chunks of up to kMc = 96 (every panel sweeps the chunk's rows of A)
//   panels of 16 columns
//   k in blocks of kKc = 256 (kKc x 16 floats = 16 KiB of the panel stay in L1 for all row tiles)
//   row tiles of 4 (a last tile of 1..3 rows)
// Partial sums between k blocks live in a stack buffer [kMc][16]; the epilogue runs after the last
// k block: v = sum; v += bias; v *= alpha; v += c (accumulate), the reference's order.
//
// Determinism: every output element is the FMA chain acc = fma(a[i], w[i], acc), i = 0..k-1, from
// 0, then the epilogue — independent of the row tile, the row range and the k tail handling, so any
// split of the rows gives the same bits.
#include "internal/impl.h"

#if defined(__aarch64__)
#include <arm_neon.h>

#include <algorithm>
#include <cstring>

namespace dvo::kernels::detail {
namespace {

constexpr int kNr = 16;
constexpr int kMr = 4;
constexpr int kKc = 256;  // a multiple of 4: only the last k block has a k tail
constexpr int kMc = 24 * kMr;

std::size_t align64(std::size_t n) { return (n + 63) / 64 * 64; }

struct Epilogue {
  float* c;
  std::ptrdiff_t ldc;
  const float* bias;
  float alpha;
  bool accumulate;
  int ncols;  // 1..16
};

// acc[j] += w[j] * lane L of av, j = 0..3 (one row, 16 columns).
template <int L>
inline void fma_lane(float32x4_t* acc, const float32x4_t* b, float32x4_t av) {
  acc[0] = vfmaq_laneq_f32(acc[0], b[0], av, L);
  acc[1] = vfmaq_laneq_f32(acc[1], b[1], av, L);
  acc[2] = vfmaq_laneq_f32(acc[2], b[2], av, L);
  acc[3] = vfmaq_laneq_f32(acc[3], b[3], av, L);
}

inline void load_b(const float* p, float32x4_t* b) {
  b[0] = vld1q_f32(p);
  b[1] = vld1q_f32(p + 4);
  b[2] = vld1q_f32(p + 8);
  b[3] = vld1q_f32(p + 12);
}

template <int MR>
inline void tile(const float* __restrict a, std::ptrdiff_t lda, const float* __restrict b, int kc,
                 float* __restrict part, bool first, const Epilogue* epi) {
  float32x4_t acc[MR][4];
#pragma GCC unroll 4
  for (int r = 0; r < MR; ++r)
#pragma GCC unroll 4
    for (int j = 0; j < 4; ++j) acc[r][j] = first ? vdupq_n_f32(0.0f) : vld1q_f32(part + r * kNr + 4 * j);
  const float* ar[MR];
#pragma GCC unroll 4
  for (int r = 0; r < MR; ++r) ar[r] = a + r * lda;
  int i = 0;
  for (; i + 4 <= kc; i += 4) {
    float32x4_t av[MR];
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) av[r] = vld1q_f32(ar[r] + i);
    float32x4_t bv[4];
    load_b(b + std::ptrdiff_t(i) * kNr, bv);
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) fma_lane<0>(acc[r], bv, av[r]);
    load_b(b + std::ptrdiff_t(i + 1) * kNr, bv);
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) fma_lane<1>(acc[r], bv, av[r]);
    load_b(b + std::ptrdiff_t(i + 2) * kNr, bv);
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) fma_lane<2>(acc[r], bv, av[r]);
    load_b(b + std::ptrdiff_t(i + 3) * kNr, bv);
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) fma_lane<3>(acc[r], bv, av[r]);
  }
  for (; i < kc; ++i) {
    float32x4_t bv[4];
    load_b(b + std::ptrdiff_t(i) * kNr, bv);
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) {
      const float32x4_t av = vld1q_dup_f32(ar[r] + i);
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) acc[r][j] = vfmaq_f32(acc[r][j], bv[j], av);
    }
  }
  if (!epi) {
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r)
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) vst1q_f32(part + r * kNr + 4 * j, acc[r][j]);
    return;
  }
  const float32x4_t alpha = vdupq_n_f32(epi->alpha);
  if (epi->ncols == kNr) {
    float32x4_t bias[4];
#pragma GCC unroll 4
    for (int j = 0; j < 4; ++j) bias[j] = epi->bias ? vld1q_f32(epi->bias + 4 * j) : vdupq_n_f32(0.0f);
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) {
      float* cr = epi->c + r * epi->ldc;
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) {
        float32x4_t v = vmulq_f32(vaddq_f32(acc[r][j], bias[j]), alpha);
        if (epi->accumulate) v = vaddq_f32(v, vld1q_f32(cr + 4 * j));
        vst1q_f32(cr + 4 * j, v);
      }
    }
    return;
  }
  // Column tail: through a 16-float buffer, only the valid columns read and written.
  const int nc = epi->ncols;
  float bias_t[kNr] = {0.0f};
  if (epi->bias) std::memcpy(bias_t, epi->bias, nc * sizeof(float));
#pragma GCC unroll 4
  for (int r = 0; r < MR; ++r) {
    float* cr = epi->c + r * epi->ldc;
    float old[kNr] = {0.0f}, res[kNr];
    if (epi->accumulate) std::memcpy(old, cr, nc * sizeof(float));
#pragma GCC unroll 4
    for (int j = 0; j < 4; ++j) {
      float32x4_t v = vmulq_f32(vaddq_f32(acc[r][j], vld1q_f32(bias_t + 4 * j)), alpha);
      if (epi->accumulate) v = vaddq_f32(v, vld1q_f32(old + 4 * j));
      vst1q_f32(res + 4 * j, v);
    }
    std::memcpy(cr, res, nc * sizeof(float));
  }
}

inline void tile_rows(int rows, const float* a, std::ptrdiff_t lda, const float* b, int kc, float* part, bool first,
                      const Epilogue* epi) {
  switch (rows) {
    case 4: tile<4>(a, lda, b, kc, part, first, epi); break;
    case 3: tile<3>(a, lda, b, kc, part, first, epi); break;
    case 2: tile<2>(a, lda, b, kc, part, first, epi); break;
    case 1: tile<1>(a, lda, b, kc, part, first, epi); break;
    default: break;
  }
}

void gemm(const float* packed, int n, int k, const float* bias, const float* a, int lda, float* c, int ldc,
          float alpha, bool accumulate, int m_begin, int m_end) {
  if (m_end <= m_begin || n <= 0) return;
  alignas(64) float part[kMc * kNr];
  const int panels = (n + kNr - 1) / kNr;
  for (int i0 = m_begin; i0 < m_end; i0 += kMc) {
    const int i1 = std::min(m_end, i0 + kMc);
    for (int p = 0; p < panels; ++p) {
      const int j0 = p * kNr;
      const float* bp = packed + std::size_t(p) * kNr * k;
      Epilogue epi{nullptr, ldc, bias ? bias + j0 : nullptr, alpha, accumulate, std::min(kNr, n - j0)};
      int k0 = 0;
      do {
        const int kc = std::min(kKc, k - k0);
        const bool first = k0 == 0, last = k0 + kc >= k;
        for (int r0 = i0; r0 < i1; r0 += kMr) {
          epi.c = c + std::ptrdiff_t(r0) * ldc + j0;
          tile_rows(std::min(kMr, i1 - r0), a + std::ptrdiff_t(r0) * lda + k0, lda, bp + std::ptrdiff_t(k0) * kNr, kc,
                    part + (r0 - i0) * kNr, first, last ? &epi : nullptr);
        }
        k0 += kc;
      } while (k0 < k);
    }
  }
}

std::size_t f32_bytes(int n, int k) { return align64(std::size_t((n + kNr - 1) / kNr) * kNr * k * sizeof(float)); }

void f32_view(const void* packed, const float* bias, int, int, PackedLinear* r) {
  r->weights = packed;
  r->bias = bias;
}

void f32_pack(const void* weights, const float*, const float* bias, int n, int k, void* out, PackedLinear* r) {
  const float* w = static_cast<const float*>(weights);
  float* dst = static_cast<float*>(out);
  for (int p = 0; p < (n + kNr - 1) / kNr; ++p) {
    float* panel = dst + std::size_t(p) * kNr * k;
    for (int j = 0; j < kNr; ++j) {
      const int col = p * kNr + j;
      for (int i = 0; i < k; ++i) panel[std::size_t(i) * kNr + j] = col < n ? w[std::size_t(col) * k + i] : 0.0f;
    }
  }
  f32_view(out, bias, n, k, r);
}

std::size_t no_scratch(const PackedLinear&, int) { return 0; }

void f32_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void*) {
  gemm(static_cast<const float*>(w.weights), w.n, w.k, w.bias, a, lda, c, ldc, alpha, accumulate, m_begin, m_end);
}

}  // namespace

extern const LinearImpl kArmNeonLinearF32{f32_bytes, f32_pack, no_scratch, f32_run, f32_view};

}  // namespace dvo::kernels::detail

#else  // not aarch64: the file is only built for aarch64 (kernels/CMakeLists.txt); keep it inert elsewhere.
namespace dvo::kernels::detail {
extern const LinearImpl kArmNeonLinearF32{};
}  // namespace dvo::kernels::detail
#endif
