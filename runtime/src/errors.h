// Status codes with a message, without exceptions and without heap allocation: the message of
// the last failure lives in a fixed thread-local buffer (read through dvo_last_error()).
#pragma once

#include <cstring>
#include <new>
#include <type_traits>

#include "dvo/dvo.h"

// Builds with exceptions (the default) turn std::bad_alloc thrown by the standard containers at
// model open and session create into DVO_ERROR_OUT_OF_MEMORY. DVO_CORE_NO_EXCEPTIONS builds
// (-fno-exceptions, docs/DEPLOYMENT.md) have no try/catch: there a failed allocation at open or
// create ends in std::terminate (abort). The frame path allocates nothing, so it is the same in both.
#if defined(__cpp_exceptions) || defined(__EXCEPTIONS)
#define DVO_HAS_EXCEPTIONS 1
#else
#define DVO_HAS_EXCEPTIONS 0
#endif

namespace dvo {

// Records `fmt` as this thread's last error and returns `status`, so call sites can write
// `return fail(DVO_ERROR_INVALID_ARGUMENT, "width %d ...", w);`.
dvo_status fail(dvo_status status, const char* fmt, ...) __attribute__((format(printf, 2, 3)));

// Prefixes this thread's last error with `context: ` (for example the file name) and returns it.
dvo_status add_context(dvo_status status, const char* context);

const char* last_error();
void clear_error();

// The integer a caller stored in an enum field of an options struct. C callers may store any int
// there, and in C++ loading an enum object whose value is outside the enumeration's range is
// undefined: validate through this copy of the object's bytes, never by reading the enum itself.
template <typename E>
int raw_enum_value(const E& e) {
  std::underlying_type_t<E> v;
  std::memcpy(&v, &e, sizeof(v));
  return static_cast<int>(v);
}

// Runs `f` (returning a dvo_status); a std::bad_alloc thrown inside it is returned as
// DVO_ERROR_OUT_OF_MEMORY, "out of memory: cannot allocate <what>". Whatever `f` built is freed by
// its owners' destructors as the exception unwinds (RAII), so the caller gets a status and no leak.
// Nested guards name the innermost thing: a guard inside a guarded call wins.
template <typename F>
dvo_status catch_alloc_failure(const char* what, F&& f) {
#if DVO_HAS_EXCEPTIONS
  try {
    return f();
  } catch (const std::bad_alloc&) {
    return fail(DVO_ERROR_OUT_OF_MEMORY, "out of memory: cannot allocate %s", what);
  }
#else
  (void)what;
  return f();
#endif
}

}  // namespace dvo

// Propagates a failing dvo_status from an internal call.
#define DVO_RETURN_IF_ERROR(expr)          \
  do {                                     \
    const dvo_status dvo_status_ = (expr); \
    if (dvo_status_ != DVO_OK) return dvo_status_; \
  } while (0)
