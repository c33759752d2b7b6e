// Injected allocation failures (alloc_counter.h) for sanitizer builds (DVO_ALLOC_COUNTER=OFF), in
// the binaries dvo_add_test(... ALLOC_FAULTS) builds: tests/cpp/test_faults.cc.
//
// ASan: malloc, calloc, realloc and the aligned allocations are weak in ASan's runtime; this file
// defines them and forwards to ASan's own (__interceptor_*), so every block is still ASan's
// (poisoned, leak-checked, hooks called). operator new and delete are weak there too: here they
// are defined over malloc and free, so a failing malloc makes operator new throw std::bad_alloc as
// libstdc++'s does. The price: ASan no longer tells new from malloc in this binary
// (alloc-dealloc-mismatch); the other test binaries keep that check.
//
// TSan: its runtime defines operator new strongly (libclang_rt.tsan_cxx, linked whole), so it
// cannot be replaced: allocation_faults_available() is false and the tests that need it skip.
#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <new>

#include "alloc_counter.h"

#if defined(__has_feature)
#if __has_feature(address_sanitizer)
#define DVO_FAULTS_ASAN 1
#endif
#endif
#if defined(__SANITIZE_ADDRESS__)
#define DVO_FAULTS_ASAN 1
#endif

#ifdef DVO_FAULTS_ASAN

extern "C" {
void* __interceptor_malloc(size_t);
void* __interceptor_calloc(size_t, size_t);
void* __interceptor_realloc(void*, size_t);
void* __interceptor_memalign(size_t, size_t);
void* __interceptor_aligned_alloc(size_t, size_t);
int __interceptor_posix_memalign(void**, size_t, size_t);
void __interceptor_free(void*);
}

namespace {
thread_local uint64_t t_allocations = 0;
thread_local uint64_t t_fail_at = 0;  // 0: none armed
thread_local bool t_fail_after = false;
thread_local bool t_failed = false;

inline bool note() {
  const uint64_t n = ++t_allocations;
  if (t_fail_at == 0 || n < t_fail_at) return false;
  if (n == t_fail_at) t_failed = true;
  return n == t_fail_at || t_fail_after;
}

inline void* refused() {
  errno = ENOMEM;
  return nullptr;
}
}  // namespace

extern "C" {
void* malloc(size_t n) { return note() ? refused() : __interceptor_malloc(n); }
void* calloc(size_t n, size_t s) { return note() ? refused() : __interceptor_calloc(n, s); }
void* realloc(void* p, size_t n) { return note() ? refused() : __interceptor_realloc(p, n); }
void* memalign(size_t a, size_t n) { return note() ? refused() : __interceptor_memalign(a, n); }
void* aligned_alloc(size_t a, size_t n) { return note() ? refused() : __interceptor_aligned_alloc(a, n); }
int posix_memalign(void** out, size_t a, size_t n) {
  return note() ? ENOMEM : __interceptor_posix_memalign(out, a, n);
}
}

namespace {
void* new_block(std::size_t n, std::size_t align) {
  for (;;) {
    void* p = align > alignof(std::max_align_t) ? memalign(align, n ? n : 1) : malloc(n ? n : 1);
    if (p) return p;
    const std::new_handler h = std::get_new_handler();
    if (!h) throw std::bad_alloc();
    h();
  }
}
void* new_block_nothrow(std::size_t n, std::size_t align) noexcept {
  try {
    return new_block(n, align);
  } catch (...) {
    return nullptr;
  }
}
constexpr std::size_t kPlain = alignof(std::max_align_t);
}  // namespace

void* operator new(std::size_t n) { return new_block(n, kPlain); }
void* operator new[](std::size_t n) { return new_block(n, kPlain); }
void* operator new(std::size_t n, const std::nothrow_t&) noexcept { return new_block_nothrow(n, kPlain); }
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept { return new_block_nothrow(n, kPlain); }
void* operator new(std::size_t n, std::align_val_t a) { return new_block(n, static_cast<std::size_t>(a)); }
void* operator new[](std::size_t n, std::align_val_t a) { return new_block(n, static_cast<std::size_t>(a)); }
void* operator new(std::size_t n, std::align_val_t a, const std::nothrow_t&) noexcept {
  return new_block_nothrow(n, static_cast<std::size_t>(a));
}
void* operator new[](std::size_t n, std::align_val_t a, const std::nothrow_t&) noexcept {
  return new_block_nothrow(n, static_cast<std::size_t>(a));
}
void operator delete(void* p) noexcept { __interceptor_free(p); }
void operator delete[](void* p) noexcept { __interceptor_free(p); }
void operator delete(void* p, std::size_t) noexcept { __interceptor_free(p); }
void operator delete[](void* p, std::size_t) noexcept { __interceptor_free(p); }
void operator delete(void* p, const std::nothrow_t&) noexcept { __interceptor_free(p); }
void operator delete[](void* p, const std::nothrow_t&) noexcept { __interceptor_free(p); }
void operator delete(void* p, std::align_val_t) noexcept { __interceptor_free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { __interceptor_free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { __interceptor_free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { __interceptor_free(p); }
void operator delete(void* p, std::align_val_t, const std::nothrow_t&) noexcept { __interceptor_free(p); }
void operator delete[](void* p, std::align_val_t, const std::nothrow_t&) noexcept { __interceptor_free(p); }

namespace dvo_test {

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

#else  // TSan (or another sanitizer): no way to make operator new fail

namespace dvo_test {

bool allocation_faults_available() { return false; }
uint64_t thread_allocations() { return 0; }
void fail_nth_allocation(uint64_t, bool) {}
bool disarm_allocation_failure() { return false; }

}  // namespace dvo_test

#endif
