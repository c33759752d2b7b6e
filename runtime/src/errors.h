// Status codes with a message, without exceptions and without heap allocation: the message of
// the last failure lives in a fixed thread-local buffer (read through dvo_last_error()).
#pragma once

#include "dvo/dvo.h"

namespace dvo {

// Records `fmt` as this thread's last error and returns `status`, so call sites can write
// `return fail(DVO_ERROR_INVALID_ARGUMENT, "width %d ...", w);`.
dvo_status fail(dvo_status status, const char* fmt, ...) __attribute__((format(printf, 2, 3)));

// Prefixes this thread's last error with `context: ` (for example the file name) and returns it.
dvo_status add_context(dvo_status status, const char* context);

const char* last_error();
void clear_error();

}  // namespace dvo

// Propagates a failing dvo_status from an internal call.
#define DVO_RETURN_IF_ERROR(expr)          \
  do {                                     \
    const dvo_status dvo_status_ = (expr); \
    if (dvo_status_ != DVO_OK) return dvo_status_; \
  } while (0)
