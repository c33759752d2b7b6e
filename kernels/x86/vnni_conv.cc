// x86_vnni 3x3 convolutions (AVX-512F).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const ConvImpl kX86VnniConvF32{};
extern const ConvImpl kX86VnniConvF16{};

}  // namespace dvo::kernels::detail
