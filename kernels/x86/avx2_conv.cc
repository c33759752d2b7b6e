// x86_avx2 3x3 convolutions (fp32 and fp16 weights).
// Placeholder: an all-null table means "not in this build" and the dispatcher runs the
// reference kernels instead. Replace with the family's kernels (internal/impl.h).
#include "internal/impl.h"

namespace dvo::kernels::detail {

extern const ConvImpl kX86Avx2ConvF32{};
extern const ConvImpl kX86Avx2ConvF16{};

}  // namespace dvo::kernels::detail
