/* Test builds of the firmware demo: counts every heap allocation by interposing malloc and its
 * relatives (the executable's definitions win over glibc's for every library, libstdc++'s
 * operator new included) and forwarding to glibc's own entry points. Same approach as
 * tests/cpp/alloc_counter.cc, in C. glibc only; a real firmware image links no such file. */
#include <stddef.h>

#include "firmware_alloc.h"

void* __libc_malloc(size_t n);
void* __libc_calloc(size_t n, size_t size);
void* __libc_realloc(void* p, size_t n);
void* __libc_memalign(size_t alignment, size_t n);
void __libc_free(void* p);

static volatile unsigned long g_allocations;

static void note(void) { __atomic_add_fetch(&g_allocations, 1UL, __ATOMIC_RELAXED); }

unsigned long firmware_allocations(void) { return __atomic_load_n(&g_allocations, __ATOMIC_RELAXED); }

void* malloc(size_t n) {
  note();
  return __libc_malloc(n);
}
void* calloc(size_t n, size_t size) {
  note();
  return __libc_calloc(n, size);
}
void* realloc(void* p, size_t n) {
  note();
  return __libc_realloc(p, n);
}
void free(void* p) { __libc_free(p); }
void* memalign(size_t alignment, size_t n) {
  note();
  return __libc_memalign(alignment, n);
}
void* aligned_alloc(size_t alignment, size_t n) {
  note();
  return __libc_memalign(alignment, n);
}
int posix_memalign(void** out, size_t alignment, size_t n) {
  void* p;
  note();
  p = __libc_memalign(alignment, n);
  if (!p) return 12; /* ENOMEM */
  *out = p;
  return 0;
}
