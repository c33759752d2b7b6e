// Arithmetic every kernel file shares. Only constexpr integer helpers live here: anything with a
// loop belongs in a file compiled without ISA flags (layout.cc) or in a template instantiated on
// a file-local type, so that no AVX-512 copy of it can be picked by the linker for an AVX2 caller.
#pragma once

#include <cstddef>

namespace dvo::kernels::detail {

// Every packed section, scratch row and arena buffer starts on a 64-byte boundary (a cache line,
// and the widest vector load: AVX-512).
constexpr std::size_t align64(std::size_t n) { return (n + 63) / 64 * 64; }

constexpr int ceil_div(int a, int b) { return (a + b - 1) / b; }

}  // namespace dvo::kernels::detail
