// <immintrin.h> for the AVX-512 files of the x86 families (vnni_*.cc). GCC 12's AVX-512 headers
// trip -Wuninitialized / -Wmaybe-uninitialized on their own _mm512_undefined_*() idiom
// ("__m512 __Y = __Y;") wherever those intrinsics are inlined, so the warnings are off for the
// rest of the including file.
#pragma once

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <immintrin.h>
