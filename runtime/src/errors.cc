#include "errors.h"

#include <cstdarg>
#include <cstdio>
#include <cstring>

namespace dvo {
namespace {
constexpr int kMessageBytes = 512;
thread_local char g_message[kMessageBytes] = "";
}  // namespace

dvo_status fail(dvo_status status, const char* fmt, ...) {
  va_list args;
  va_start(args, fmt);
  std::vsnprintf(g_message, kMessageBytes, fmt, args);
  va_end(args);
  return status;
}

dvo_status add_context(dvo_status status, const char* context) {
  char old[kMessageBytes];
  std::memcpy(old, g_message, kMessageBytes);
  std::snprintf(g_message, kMessageBytes, "%s: %.*s", context, kMessageBytes / 2, old);
  return status;
}

const char* last_error() { return g_message; }
void clear_error() { g_message[0] = '\0'; }

}  // namespace dvo
