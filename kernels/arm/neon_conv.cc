// arm_neon 3x3 convolutions.
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const ConvImpl kArmNeonConvF32{};
extern const ConvImpl kArmNeonConvF16{};

}  // namespace dvo::kernels::detail
