// The ISA-independent half of the SIMD attention kernels (float_ops.h), included by
// kernels/x86/avx2_float_ops.cc, vnni_float_ops.cc and kernels/arm/neon_float_ops.cc inside their
// anonymous namespace after they define, for R = 1..kRows query rows:
//   kRows, kKeyTile                       the tile sizes
//   score_rows<R>(q, kt, nkp, hd, scale, s)   s[r][t] = scale <q_r, k_t> against transposed keys
//   softmax_unnormalised(s_row, n) -> 1/sum   exp(s - max) in place
//   weighted_value_rows<R>(s, nkp, v, ldv, n, hd, inv, out)   out_r = inv_r sum_t s[r][t] v_t
// Not a standalone header.

int padded_keys(int n_keys) { return (n_keys + kKeyTile - 1) / kKeyTile * kKeyTile; }

// Transposed keys (padded_keys x head_dim), the head's values packed (n_keys x head_dim), kRows
// rows of scores.
std::size_t attention_scratch_floats(int n_keys, int head_dim) {
  return std::size_t(padded_keys(n_keys)) * std::size_t(2 * head_dim + kRows);
}

// vp[t][0 .. head_dim) = v[t][col ..]: the value tiles then stream contiguous memory instead of
// rows 3 x dim floats apart (measured: the strided reads made the value product twice as slow as
// the scores).
void pack_values(const ref::AttentionArgs& g, std::ptrdiff_t col, float* vp) {
  for (int t = 0; t < g.n_keys; ++t)
    std::memcpy(vp + std::ptrdiff_t(t) * g.head_dim, g.v + std::ptrdiff_t(t) * g.ldv + col,
                std::size_t(g.head_dim) * sizeof(float));
}

// kt[d * nkp + t] = k[t][col + d]; keys n_keys .. nkp-1 are zero.
void transpose_keys(const ref::AttentionArgs& g, std::ptrdiff_t col, int nkp, float* kt) {
  const int hd = g.head_dim;
  for (int t = 0; t < g.n_keys; ++t) {
    const float* kr = g.k + std::ptrdiff_t(t) * g.ldk + col;
    for (int d = 0; d < hd; ++d) kt[std::ptrdiff_t(d) * nkp + t] = kr[d];
  }
  for (int d = 0; d < hd; ++d)
    for (int t = g.n_keys; t < nkp; ++t) kt[std::ptrdiff_t(d) * nkp + t] = 0.0f;
}

// R query rows from q0: their q rows are read (scores) before their out rows, which may alias
// them, are written.
template <int R>
void attention_rows(const ref::AttentionArgs& g, std::ptrdiff_t col, int q0, const float* kt, const float* vp,
                    int nkp, float* s) {
  const float* q[R];
  float* out[R];
  for (int r = 0; r < R; ++r) {
    q[r] = g.q + std::ptrdiff_t(q0 + r) * g.ldq + col;
    out[r] = g.out + std::ptrdiff_t(q0 + r) * g.ldo + col;
  }
  score_rows<R>(q, kt, nkp, g.head_dim, g.scale, s);
  float inv[R];
  for (int r = 0; r < R; ++r) inv[r] = softmax_unnormalised(s + std::ptrdiff_t(r) * nkp, g.n_keys);
  weighted_value_rows<R>(s, nkp, vp, g.head_dim, g.n_keys, g.head_dim, inv, out);
}

void attention(const ref::AttentionArgs& g, int head, int q_begin, int q_end, float* scratch) {
  if (g.head_dim <= 0 || g.n_keys <= 0 || q_begin >= q_end) return;
  const std::ptrdiff_t col = std::ptrdiff_t(head) * g.head_dim;
  const int nkp = padded_keys(g.n_keys);
  float* kt = scratch;
  float* vp = kt + std::size_t(nkp) * g.head_dim;
  float* s = vp + std::size_t(nkp) * g.head_dim;
  transpose_keys(g, col, nkp, kt);
  pack_values(g, col, vp);
  int q = q_begin;
  for (; q + kRows <= q_end; q += kRows) attention_rows<kRows>(g, col, q, kt, vp, nkp, s);
  switch (q_end - q) {
    case 3: attention_rows<3>(g, col, q, kt, vp, nkp, s); break;
    case 2: attention_rows<2>(g, col, q, kt, vp, nkp, s); break;
    case 1: attention_rows<1>(g, col, q, kt, vp, nkp, s); break;
    default: break;
  }
}
