// arm_neon fp16-weight Linear (widened to fp32).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const LinearImpl kArmNeonLinearF16{};

}  // namespace dvo::kernels::detail
