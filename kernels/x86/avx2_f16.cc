// x86_avx2 fp16-weight Linear (F16C widening, FMA).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const LinearImpl kX86Avx2LinearF16{};

}  // namespace dvo::kernels::detail
