// The allocation counter of alloc_counter.h for sanitizer builds (DVO_ALLOC_COUNTER=OFF).
// alloc_counter.cc interposes malloc, which would fight ASan's and TSan's own allocators; here the
// sanitizer's allocator reports every allocation through its malloc hook instead (operator new,
// aligned_alloc and posix_memalign included), so the zero-allocation tests keep their meaning.
#include <sanitizer/allocator_interface.h>

#include <atomic>
#include <cstddef>

#include "alloc_counter.h"

namespace {
std::atomic<bool> g_counting{false};
std::atomic<uint64_t> g_count{0};

void on_malloc(const volatile void*, size_t) {
  if (g_counting.load(std::memory_order_relaxed)) g_count.fetch_add(1, std::memory_order_relaxed);
}
void on_free(const volatile void*) {}

// Installed before main: hooks must be in place before the first counted allocation.
const bool g_installed = __sanitizer_install_malloc_and_free_hooks(on_malloc, on_free) != 0;
}  // namespace

namespace dvo_test {

void start_counting_allocations() {
  if (!g_installed) __builtin_trap();  // a sanitizer runtime without hooks: the count would lie
  g_count.store(0);
  g_counting.store(true);
}

uint64_t stop_counting_allocations() {
  g_counting.store(false);
  return g_count.load();
}

}  // namespace dvo_test
