// The one implementation of the packed layouts (internal/layout.h). Packing runs once per layer
// when a model is opened (or when the converter writes a pre-packed file), so plain C++ is enough;
// this file is compiled without ISA flags, like dispatch.cc.
#include "internal/layout.h"

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <limits>

#include "internal/common.h"

namespace dvo::kernels::detail {
namespace {

std::size_t side_bytes(const PanelLayout& l, int n, Side side) {
  switch (side) {
    case Side::kNone: return 0;
    case Side::kScales:
    case Side::kColSums: return align64(std::size_t(layout_panels(l, n)) * l.nr * 4);
    case Side::kMaxAbsHalf: return 64;
  }
  return 0;
}

// Index of W[col][i] in the weights section, in elements.
struct Placement {
  std::size_t kb_count, nr, kb;
  std::size_t at(int col, int i) const {
    const std::size_t p = std::size_t(col) / nr, j = std::size_t(col) % nr;
    const std::size_t b = std::size_t(i) / kb, t = std::size_t(i) % kb;
    return ((p * kb_count + b) * nr + j) * kb + t;
  }
};

Placement placement(const PanelLayout& l, int k) {
  return Placement{std::size_t(layout_k_blocks(l, k)), l.nr, l.kb};
}

bool row_major(const PanelLayout& l) { return l.nr == 1 && l.kb == 1; }

// Source rows of `segments` runs of `seg` elements; run s, element c goes to packed column
// s * seg_pad + c.
template <typename T>
void place(const PanelLayout& l, const T* src, int n, int segments, int seg, int seg_pad, T* dst) {
  const int k = segments * seg_pad;
  if (row_major(l) && seg == seg_pad) {
    if (n > 0 && k > 0) std::memcpy(dst, src, std::size_t(n) * k * sizeof(T));
    return;
  }
  const Placement at = placement(l, k);
  for (int col = 0; col < n; ++col) {
    const T* row = src + std::size_t(col) * segments * seg;
    for (int s = 0; s < segments; ++s)
      for (int c = 0; c < seg; ++c) dst[at.at(col, s * seg_pad + c)] = row[std::size_t(s) * seg + c];
  }
}

// The inverse of place: packed column s * seg_pad + c back to source run s, element c.
template <typename T>
void gather(const PanelLayout& l, const T* packed, int n, int segments, int seg, int seg_pad, T* dst) {
  const int k = segments * seg_pad;
  if (row_major(l) && seg == seg_pad) {
    if (n > 0 && k > 0) std::memcpy(dst, packed, std::size_t(n) * k * sizeof(T));
    return;
  }
  const Placement at = placement(l, k);
  for (int col = 0; col < n; ++col) {
    T* row = dst + std::size_t(col) * segments * seg;
    for (int s = 0; s < segments; ++s)
      for (int c = 0; c < seg; ++c) row[std::size_t(s) * seg + c] = packed[at.at(col, s * seg_pad + c)];
  }
}

void place_any(const PanelLayout& l, const void* w, int n, int segments, int seg, int seg_pad, void* out) {
  switch (l.elem_bytes) {
    case 4: place(l, static_cast<const uint32_t*>(w), n, segments, seg, seg_pad, static_cast<uint32_t*>(out)); break;
    case 2: place(l, static_cast<const uint16_t*>(w), n, segments, seg, seg_pad, static_cast<uint16_t*>(out)); break;
    default: place(l, static_cast<const uint8_t*>(w), n, segments, seg, seg_pad, static_cast<uint8_t*>(out)); break;
  }
}

void gather_any(const PanelLayout& l, const void* packed, int n, int segments, int seg, int seg_pad, void* w) {
  switch (l.elem_bytes) {
    case 4:
      gather(l, static_cast<const uint32_t*>(packed), n, segments, seg, seg_pad, static_cast<uint32_t*>(w));
      break;
    case 2:
      gather(l, static_cast<const uint16_t*>(packed), n, segments, seg, seg_pad, static_cast<uint16_t*>(w));
      break;
    default:
      gather(l, static_cast<const uint8_t*>(packed), n, segments, seg, seg_pad, static_cast<uint8_t*>(w));
      break;
  }
}

void write_side(Side side, const void* w, const float* scales, int n, int k, uint8_t* dst) {
  switch (side) {
    case Side::kNone: break;
    case Side::kScales:
      if (n > 0) std::memcpy(dst, scales, std::size_t(n) * sizeof(float));
      break;
    case Side::kColSums: {
      const int8_t* q = static_cast<const int8_t*>(w);
      for (int j = 0; j < n; ++j) {
        int32_t s = 0;
        for (int i = 0; i < k; ++i) s += q[std::size_t(j) * k + i];
        std::memcpy(dst + 4 * std::size_t(j), &s, 4);
      }
      break;
    }
    case Side::kMaxAbsHalf: {
      // |h| orders like the magnitude once the sign bit is cleared; NaN and Inf never reach here
      // (the model file refuses them at open).
      const uint16_t* h = static_cast<const uint16_t*>(w);
      uint16_t wmax = 0;
      for (std::size_t i = 0; i < std::size_t(n) * k; ++i) wmax = std::max<uint16_t>(wmax, h[i] & 0x7FFFu);
      std::memcpy(dst, &wmax, sizeof(wmax));
      break;
    }
  }
}

}  // namespace

int layout_panels(const PanelLayout& l, int n) { return ceil_div(n, l.nr); }

int layout_k_blocks(const PanelLayout& l, int k) {
  return ceil_div(ceil_div(k, l.kb), l.k_blocks_multiple) * l.k_blocks_multiple;
}

std::size_t layout_weight_bytes(const PanelLayout& l, int n, int k) {
  return align64(std::size_t(layout_panels(l, n)) * layout_k_blocks(l, k) * l.nr * l.kb * l.elem_bytes);
}

std::size_t layout_bytes(const PanelLayout& l, int n, int k) {
  return layout_weight_bytes(l, n, k) + side_bytes(l, n, l.sides[0]) + side_bytes(l, n, l.sides[1]);
}

std::size_t layout_side_offset(const PanelLayout& l, int n, int k, Side side) {
  std::size_t offset = layout_weight_bytes(l, n, k);
  for (Side s : l.sides) {
    if (s == Side::kNone) break;
    if (s == side) return offset;
    offset += side_bytes(l, n, s);
  }
  return std::numeric_limits<std::size_t>::max();
}

void layout_pack(const PanelLayout& l, const void* w, const float* scales, int n, int k, void* out) {
  layout_pack_padded(l, w, scales, n, 1, k, k, out);
}

void layout_pack_padded(const PanelLayout& l, const void* w, const float* scales, int n, int segments, int seg,
                        int seg_pad, void* out) {
  const int k = segments * seg_pad;
  uint8_t* base = static_cast<uint8_t*>(out);
  std::memset(base, 0, layout_bytes(l, n, k));
  place_any(l, w, n, segments, seg, seg_pad, base);
  // The side tables read the source rows: its padding would add only zeros.
  for (Side s : l.sides)
    if (s != Side::kNone) write_side(s, w, scales, n, segments * seg, base + layout_side_offset(l, n, k, s));
}

void layout_unpack(const PanelLayout& l, const void* packed, int n, int k, void* w, float* scales) {
  layout_unpack_padded(l, packed, n, 1, k, k, w, scales);
}

void layout_unpack_padded(const PanelLayout& l, const void* packed, int n, int segments, int seg, int seg_pad, void* w,
                          float* scales) {
  gather_any(l, packed, n, segments, seg, seg_pad, w);
  const std::size_t at = layout_side_offset(l, n, segments * seg_pad, Side::kScales);
  if (scales && at != std::numeric_limits<std::size_t>::max() && n > 0)
    std::memcpy(scales, static_cast<const uint8_t*>(packed) + at, std::size_t(n) * sizeof(float));
}

void layout_view(const PanelLayout& l, const void* packed, int n, int k, PackedLinear* r) {
  const uint8_t* base = static_cast<const uint8_t*>(packed);
  auto side = [&](Side s) -> const void* {
    const std::size_t at = layout_side_offset(l, n, k, s);
    return at == std::numeric_limits<std::size_t>::max() ? nullptr : base + at;
  };
  r->weights = base;
  r->scales = static_cast<const float*>(side(Side::kScales));
  r->col_sums = static_cast<const int32_t*>(side(Side::kColSums));
  r->weight_max_half = static_cast<const uint16_t*>(side(Side::kMaxAbsHalf));
}

}  // namespace dvo::kernels::detail
