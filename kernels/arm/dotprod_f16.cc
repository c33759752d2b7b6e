// arm_dotprod fp16 Linear (native fp16 arithmetic where the CPU has it).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const LinearImpl kArmDotprodLinearF16{};

}  // namespace dvo::kernels::detail
