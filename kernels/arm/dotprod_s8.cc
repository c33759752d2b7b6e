// arm_dotprod int8 Linear (sdot).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const LinearImpl kArmDotprodLinearS8{};

}  // namespace dvo::kernels::detail
