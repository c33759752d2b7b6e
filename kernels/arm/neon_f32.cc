// arm_neon fp32 Linear (NEON FMA).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const LinearImpl kArmNeonLinearF32{};

}  // namespace dvo::kernels::detail
