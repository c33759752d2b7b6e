// Packed weight layouts as data. Every kernel family stores a weight matrix W [n][k] (a Linear
// layer, or a convolution's OHWI weights with k = kernel * kernel * in_c) in one shape:
//
//   weights  [P = ceil(n / nr)][KB][nr][kb]    element (p, b, j, i) = W[p*nr + j][b*kb + i]
//            KB = ceil(k / kb) rounded up to a multiple of k_blocks_multiple; zero padded
//   then up to two side tables, each starting on a 64-byte boundary, in `sides` order:
//     kScales      [P*nr] float  the per-output-channel int8 scales (zero padded)
//     kColSums     [P*nr] int32  sum_k q[j][k] (u8 x s8 kernels remove their +128 offset with it)
//     kMaxAbsHalf  one 64-byte block holding max |w| as IEEE half bits (arm_dotprod's fp16
//                  kernel scales its activations by it to stay inside the fp16 range)
//
// The row-major file layout is nr = kb = 1. A family's table (internal/impl.h) names its layout;
// packing, unpacking, the packed size and the in-place view of pre-packed bytes all come from
// that one description (layout.cc, compiled without ISA flags), and the converter reaches the
// same code through libdvo_pack (converter/dvo_pack.cc), so the file and the runtime cannot
// disagree about a byte.
#pragma once

#include <cstddef>
#include <cstdint>

#include "dvo/kernels/linear.h"

namespace dvo::kernels::detail {

enum class Side : uint8_t { kNone = 0, kScales, kColSums, kMaxAbsHalf };

struct PanelLayout {
  uint8_t elem_bytes = 4;          // 4: fp32, 2: IEEE half bits, 1: int8
  uint16_t nr = 1;                 // output columns per panel
  uint8_t kb = 1;                  // consecutive k values per block
  uint8_t k_blocks_multiple = 1;   // KB is rounded up to a multiple of this
  Side sides[2] = {Side::kNone, Side::kNone};
};

int layout_panels(const PanelLayout& l, int n);
int layout_k_blocks(const PanelLayout& l, int k);
// Bytes of the weights section (64-byte aligned), and of the whole packed tensor.
std::size_t layout_weight_bytes(const PanelLayout& l, int n, int k);
std::size_t layout_bytes(const PanelLayout& l, int n, int k);
// Byte offset of a side table, or SIZE_MAX when the layout has none of that kind.
std::size_t layout_side_offset(const PanelLayout& l, int n, int k, Side side);

// Packs row-major W [n][k] (elements of elem_bytes) and, for kScales, `scales` [n] into `out`
// (layout_bytes long): every byte is written, padding zero.
void layout_pack(const PanelLayout& l, const void* w, const float* scales, int n, int k, void* out);
// layout_pack of a source whose rows are `segments` runs of `seg` elements, each padded with zeros
// to `seg_pad` in the packed matrix (a convolution's taps, their input channels padded to the
// kernel's channel group): the packed matrix is [n][segments * seg_pad].
void layout_pack_padded(const PanelLayout& l, const void* w, const float* scales, int n, int segments, int seg,
                        int seg_pad, void* out);
// The inverse: W [n][k] into `w`, and the scales [n] into `scales` when both exist.
void layout_unpack(const PanelLayout& l, const void* packed, int n, int k, void* w, float* scales);
// The inverse of layout_pack_padded: W [n][segments * seg] without the padding.
void layout_unpack_padded(const PanelLayout& l, const void* packed, int n, int segments, int seg, int seg_pad, void* w,
                          float* scales);
// Points weights, scales, col_sums and weight_max_half of `r` into packed bytes.
void layout_view(const PanelLayout& l, const void* packed, int n, int k, PackedLinear* r);

}  // namespace dvo::kernels::detail
