// pthread_create interposed (thread_faults.h). The executable's definition wins over libc's for
// every caller, libstdc++'s std::thread included, as alloc_counter.cc's malloc does. The real one:
// libc's through dlsym(RTLD_NEXT) in plain builds; under ASan or TSan the sanitizer's own
// interceptor (pthread_create is weak in their runtimes), so the sanitizer still sees every thread.
#include "thread_faults.h"

#include <dlfcn.h>
#include <pthread.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>

#if defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(thread_sanitizer)
#define DVO_THREAD_FAULTS_SANITIZER 1
#endif
#endif
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define DVO_THREAD_FAULTS_SANITIZER 1
#endif

using CreateFn = int (*)(pthread_t*, const pthread_attr_t*, void* (*)(void*), void*);

#ifdef DVO_THREAD_FAULTS_SANITIZER
extern "C" int __interceptor_pthread_create(pthread_t*, const pthread_attr_t*, void* (*)(void*), void*);
#endif

namespace {

CreateFn resolve() {
#ifdef DVO_THREAD_FAULTS_SANITIZER
  return &__interceptor_pthread_create;
#else
  void* f = dlsym(RTLD_NEXT, "pthread_create");
  if (!f) {
    std::fprintf(stderr, "thread_faults: cannot find the real pthread_create\n");
    std::abort();
  }
  return reinterpret_cast<CreateFn>(f);
#endif
}

// Resolved before main: no test thread exists yet, and dlsym is not called mid-test.
const CreateFn g_real = resolve();
std::atomic<int> g_calls{0};
std::atomic<int> g_fail_at{0};  // 0: none armed
std::atomic<int> g_error{EAGAIN};
std::atomic<bool> g_failed{false};

}  // namespace

extern "C" int pthread_create(pthread_t* thread, const pthread_attr_t* attr, void* (*fn)(void*), void* arg) {
  const int n = g_calls.fetch_add(1) + 1;
  int armed = g_fail_at.load();
  if (armed != 0 && n == armed && g_fail_at.compare_exchange_strong(armed, 0)) {
    g_failed.store(true);
    return g_error.load();
  }
  return (g_real ? g_real : resolve())(thread, attr, fn, arg);
}

namespace dvo_test {

int thread_creations() { return g_calls.load(); }

void fail_nth_thread_creation(int n, int error) {
  g_failed.store(false);
  g_error.store(error);
  g_fail_at.store(g_calls.load() + (n < 1 ? 1 : n));
}

bool disarm_thread_creation_failure() {
  g_fail_at.store(0);
  return g_failed.exchange(false);
}

}  // namespace dvo_test
