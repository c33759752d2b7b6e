// The allocation counter of alloc_counter.h for sanitizer builds (DVO_ALLOC_COUNTER=OFF).
// alloc_counter.cc interposes malloc, which would fight ASan's and TSan's own allocators; here the
// sanitizer's allocator reports every allocation through its malloc hook instead (operator new,
// aligned_alloc and posix_memalign included), so the zero-allocation tests keep their meaning.
//
// One kind of allocation is not counted: the sanitizer runtime's own, as a thread starts. ASan's
// thread start-up (AsanThread::Init) reads the new thread's stack bounds with glibc's
// pthread_getattr_np, which allocates (and frees) three small blocks through the user allocator,
// on the new thread, before the thread's own function runs. A session's workers start in
// dvo_session_create, and a test that starts counting right after it may catch that start-up
// still running: those allocations are the sanitizer's, not the runtime's (a plain build makes
// none; alloc_counter.cc counts everything there). The runtime itself never calls
// pthread_getattr_np, so an allocation with it on the stack is the sanitizer's.
//
// live_heap_blocks() counts every block the hooks see, the sanitizer's thread start-up included
// (it frees those blocks again before the thread's function runs). Injected allocation failures are
// in alloc_faults_sanitizer.cc.
#include <dlfcn.h>
#include <execinfo.h>
#include <sanitizer/allocator_interface.h>

#include <atomic>
#include <cstddef>
#include <cstring>

#include "alloc_counter.h"

namespace {
std::atomic<bool> g_counting{false};
std::atomic<uint64_t> g_count{0};
std::atomic<int64_t> g_live{0};  // blocks allocated minus blocks freed since the hooks went in
thread_local bool t_in_hook = false;  // backtrace() inside the hook must not recurse into it

bool from_sanitizer_thread_start() {
  void* frames[48];
  const int n = backtrace(frames, 48);
  for (int i = 0; i < n; ++i) {
    Dl_info info;
    // glibc exports it as pthread_getattr_np (and __pthread_getattr_np on some versions).
    if (dladdr(frames[i], &info) && info.dli_sname && std::strstr(info.dli_sname, "pthread_getattr_np")) return true;
  }
  return false;
}

void on_malloc(const volatile void*, size_t) {
  g_live.fetch_add(1, std::memory_order_relaxed);
  if (!g_counting.load(std::memory_order_relaxed) || t_in_hook) return;
  // Only while counting: a passing test has no allocation to look at, so this costs nothing there.
  t_in_hook = true;
  if (!from_sanitizer_thread_start()) g_count.fetch_add(1, std::memory_order_relaxed);
  t_in_hook = false;
}
void on_free(const volatile void* p) {
  if (p) g_live.fetch_sub(1, std::memory_order_relaxed);
}

bool install() {
  // backtrace() loads the unwinder (libgcc_s) on its first call, which allocates: do that now,
  // before any counting.
  void* warm[4];
  backtrace(warm, 4);
  return __sanitizer_install_malloc_and_free_hooks(on_malloc, on_free) != 0;
}
// Installed before main: hooks must be in place before the first counted allocation.
const bool g_installed = install();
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

int64_t live_heap_blocks() {
  if (!g_installed) __builtin_trap();
  return g_live.load();
}

int64_t live_heap_bytes() { return static_cast<int64_t>(__sanitizer_get_current_allocated_bytes()); }

}  // namespace dvo_test
