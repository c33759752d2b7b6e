// The ISA-independent half of the SIMD attention kernels (float_ops.h), included by
// kernels/x86/avx2_float_ops.cc and kernels/arm/neon_float_ops.cc inside their anonymous
// namespace after they define kRows, kKeyTile and attention_rows<R> (R = 1..kRows query rows:
// scores against the transposed keys, softmax, weighted values). Not a standalone header.

int padded_keys(int n_keys) { return (n_keys + kKeyTile - 1) / kKeyTile * kKeyTile; }

// Transposed keys (padded_keys x head_dim) plus kRows rows of scores.
std::size_t attention_scratch_floats(int n_keys, int head_dim) {
  return std::size_t(padded_keys(n_keys)) * std::size_t(head_dim + kRows);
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

void attention(const ref::AttentionArgs& g, int head, int q_begin, int q_end, float* scratch) {
  if (g.head_dim <= 0 || g.n_keys <= 0 || q_begin >= q_end) return;
  const std::ptrdiff_t col = std::ptrdiff_t(head) * g.head_dim;
  const int nkp = padded_keys(g.n_keys);
  float* kt = scratch;
  float* s = scratch + std::size_t(nkp) * g.head_dim;
  transpose_keys(g, col, nkp, kt);
  int q = q_begin;
  for (; q + kRows <= q_end; q += kRows) attention_rows<kRows>(g, col, q, kt, nkp, s);
  switch (q_end - q) {
    case 3: attention_rows<3>(g, col, q, kt, nkp, s); break;
    case 2: attention_rows<2>(g, col, q, kt, nkp, s); break;
    case 1: attention_rows<1>(g, col, q, kt, nkp, s); break;
    default: break;
  }
}
