// The packed layout of every (family, weight type): the one place its numbers are written. The
// family table (dispatch.cc) packs by them, the kernels read their panel widths from them, and
// the converter packs files by them through libdvo_pack, for any family on any build machine.
// Shapes: internal/layout.h. Convolutions use the same descriptions for their OHWI weights seen as
// a matrix [out_c][kernel * kernel * in_c].
#pragma once

#include "internal/layout.h"

namespace dvo::kernels::detail {

// fp32 / fp16 weights in panels of `nr` output columns, k-major inside a panel: [P][k][nr].
constexpr PanelLayout kmajor_layout(int elem_bytes, int nr, Side side = Side::kNone) {
  return PanelLayout{uint8_t(elem_bytes), uint16_t(nr), 1, 1, {side, Side::kNone}};
}
// int8 weights in panels of `nr` columns, k in blocks of `kb`: [P][KB][nr][kb], then the sides.
constexpr PanelLayout s8_layout(int nr, int kb, int k_blocks_multiple, Side first, Side second = Side::kNone) {
  return PanelLayout{1, uint16_t(nr), uint8_t(kb), uint8_t(k_blocks_multiple), {first, second}};
}

// No layout of the family's own: its layers of that weight type read the reference layout in place.
inline constexpr PanelLayout kNoLayout = PanelLayout{0, 1, 1, 1, {Side::kNone, Side::kNone}};
// reference: the file's own row-major [n][k] (int8 followed by its scales).
inline constexpr PanelLayout kReferenceF32Layout = kmajor_layout(4, 1);
inline constexpr PanelLayout kReferenceF16Layout = kmajor_layout(2, 1);
inline constexpr PanelLayout kReferenceS8Layout = s8_layout(1, 1, 1, Side::kScales);
// x86_avx2: 16-column panels. int8 in 4-byte k groups, one int32 lane of vpmaddwd / vpdpbusd.
inline constexpr PanelLayout kX86Avx2F32Layout = kmajor_layout(4, 16);
inline constexpr PanelLayout kX86Avx2F16Layout = kmajor_layout(2, 16);
inline constexpr PanelLayout kX86Avx2S8Layout = s8_layout(16, 4, 1, Side::kScales);
// x86_vnni: fp32 in 32-column panels (2 zmm); int8 as x86_avx2 plus the column sums that remove
// the +128 of its u8 activations.
inline constexpr PanelLayout kX86VnniF32Layout = kmajor_layout(4, 32);
inline constexpr PanelLayout kX86VnniF16Layout = kmajor_layout(2, 16);
inline constexpr PanelLayout kX86VnniS8Layout = s8_layout(16, 4, 1, Side::kColSums, Side::kScales);
inline constexpr PanelLayout kX86VnniConvF32Layout = kmajor_layout(4, 32);
inline constexpr PanelLayout kX86VnniConvF16Layout = kmajor_layout(2, 32);
// x86_vnni int8 convolutions: 32-channel panels of 4-byte input-channel groups (two zmm of
// vpdpbusd lanes), the column sums that remove the +128 of a signed map read as u8, the scales.
inline constexpr PanelLayout kX86VnniConvS8Layout = s8_layout(32, 4, 1, Side::kColSums, Side::kScales);
// arm_neon: 16-column panels; int8 in 4-column panels of 16-byte k blocks (smull / sadalp).
inline constexpr PanelLayout kArmNeonF32Layout = kmajor_layout(4, 16);
inline constexpr PanelLayout kArmNeonF16Layout = kmajor_layout(2, 16);
inline constexpr PanelLayout kArmNeonS8Layout = s8_layout(4, 16, 1, Side::kScales);
// Every Arm family's int8 convolutions: 16-channel panels of 4-byte input-channel groups, the
// x86_avx2 arrangement (arm_neon: smull / sadalp; arm_dotprod and arm_i8mm: sdot).
inline constexpr PanelLayout kArmConvS8Layout = s8_layout(16, 4, 1, Side::kScales);
// arm_dotprod: int8 in sdot's 4-byte k groups, a multiple of 4 groups (16 k) per panel; fp16
// followed by max |w| for its native-fp16 kernel.
inline constexpr PanelLayout kArmDotprodF16Layout = kmajor_layout(2, 16, Side::kMaxAbsHalf);
inline constexpr PanelLayout kArmDotprodS8Layout = s8_layout(16, 4, 4, Side::kScales);
// arm_i8mm: int8 in smmla's 8-byte k-blocks, two columns' blocks side by side (one 16-byte right
// operand), a multiple of 2 blocks (16 k) per panel; fp32 and fp16 as arm_dotprod.
inline constexpr PanelLayout kArmI8mmS8Layout = s8_layout(16, 8, 2, Side::kScales);

}  // namespace dvo::kernels::detail
