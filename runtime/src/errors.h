// Status codes with a message, without exceptions and without heap allocation: the message of
// the last failure lives in a fixed thread-local buffer (read through dvo_last_error()).
#pragma once

#include <cstring>
#include <type_traits>

#include "dvo/dvo.h"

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

}  // namespace dvo

// Propagates a failing dvo_status from an internal call.
#define DVO_RETURN_IF_ERROR(expr)          \
  do {                                     \
    const dvo_status dvo_status_ = (expr); \
    if (dvo_status_ != DVO_OK) return dvo_status_; \
  } while (0)
