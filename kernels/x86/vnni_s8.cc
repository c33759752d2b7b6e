// x86_vnni int8 Linear (vpdpbusd: AVX-512 VNNI or AVX-VNNI).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const LinearImpl kX86VnniLinearS8{};

}  // namespace dvo::kernels::detail
