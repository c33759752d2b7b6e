// arm_neon int8 Linear without dot product (smull / sadalp).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const LinearImpl kArmNeonLinearS8{};

}  // namespace dvo::kernels::detail
