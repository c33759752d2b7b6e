#include "alloc_counter.h"

#include <atomic>
#include <cerrno>
#include <cstddef>
#include <cstring>

#include <malloc.h>

extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
void __libc_free(void*);
}

namespace {
std::atomic<bool> g_counting{false};
std::atomic<uint64_t> g_count{0};
std::atomic<int64_t> g_live{0};  // blocks allocated minus blocks freed, all threads
std::atomic<int64_t> g_live_bytes{0};  // their usable sizes

// Per thread: its allocations so far and the armed failure (static TLS of the executable: reading
// it allocates nothing).
thread_local uint64_t t_allocations = 0;
thread_local uint64_t t_fail_at = 0;  // 0: none armed
thread_local bool t_fail_after = false;
thread_local bool t_failed = false;

// Counts the allocation; true when it must fail.
inline bool note() {
  if (g_counting.load(std::memory_order_relaxed)) g_count.fetch_add(1, std::memory_order_relaxed);
  const uint64_t n = ++t_allocations;
  if (t_fail_at == 0 || n < t_fail_at) return false;
  if (n == t_fail_at) t_failed = true;
  return n == t_fail_at || t_fail_after;
}

inline void* born(void* p) {
  if (p) {
    g_live.fetch_add(1, std::memory_order_relaxed);
    g_live_bytes.fetch_add(static_cast<int64_t>(malloc_usable_size(p)), std::memory_order_relaxed);
  }
  return p;
}

inline void dying(void* p) {
  if (p) {
    g_live.fetch_sub(1, std::memory_order_relaxed);
    g_live_bytes.fetch_sub(static_cast<int64_t>(malloc_usable_size(p)), std::memory_order_relaxed);
  }
}

inline void* refused() {
  errno = ENOMEM;
  return nullptr;
}
}  // namespace

extern "C" {
void* malloc(size_t n) {
  if (note()) return refused();
  return born(__libc_malloc(n));
}
void* calloc(size_t n, size_t s) {
  if (note()) return refused();
  return born(__libc_calloc(n, s));
}
void* realloc(void* p, size_t n) {
  if (note()) return refused();  // p stays valid, as after a real failure
  const int64_t old_bytes = p ? static_cast<int64_t>(malloc_usable_size(p)) : 0;
  void* q = __libc_realloc(p, n);
  if (q || n == 0) {  // p was freed or moved into q (glibc frees p for n == 0)
    if (p) {
      g_live.fetch_sub(1, std::memory_order_relaxed);
      g_live_bytes.fetch_sub(old_bytes, std::memory_order_relaxed);
    }
    born(q);
  }
  return q;
}
void free(void* p) {
  dying(p);
  __libc_free(p);
}
void* memalign(size_t a, size_t n) {
  if (note()) return refused();
  return born(__libc_memalign(a, n));
}
void* aligned_alloc(size_t a, size_t n) {
  if (note()) return refused();
  return born(__libc_memalign(a, n));
}
int posix_memalign(void** out, size_t a, size_t n) {
  if (note()) return ENOMEM;
  void* p = born(__libc_memalign(a, n));
  if (!p) return ENOMEM;
  *out = p;
  return 0;
}
}

namespace dvo_test {

void start_counting_allocations() {
  g_count.store(0);
  g_counting.store(true);
}

uint64_t stop_counting_allocations() {
  g_counting.store(false);
  return g_count.load();
}

int64_t live_heap_blocks() { return g_live.load(); }
int64_t live_heap_bytes() { return g_live_bytes.load(); }

bool allocation_faults_available() { return true; }

uint64_t thread_allocations() { return t_allocations; }

void fail_nth_allocation(uint64_t n, bool and_after) {
  t_failed = false;
  t_fail_after = and_after;
  t_fail_at = t_allocations + (n == 0 ? 1 : n);
}

bool disarm_allocation_failure() {
  t_fail_at = 0;
  t_fail_after = false;
  const bool failed = t_failed;
  t_failed = false;
  return failed;
}

}  // namespace dvo_test
