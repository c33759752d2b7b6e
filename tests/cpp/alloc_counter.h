// Counts heap allocations made by any thread while counting is on. The test binary interposes
// malloc and friends (operator new goes through malloc in libstdc++), forwarding to glibc.
//
// The same binaries can make an allocation fail and count live blocks (the fault-injection tests,
// tests/cpp/test_faults.cc; docs/RELIABILITY.md, "Faults injected").
#pragma once

#include <cstdint>

namespace dvo_test {

void start_counting_allocations();
// Returns the allocations since start and stops counting.
uint64_t stop_counting_allocations();

// ---- live blocks and injected allocation failures ------------------------------------------
// Heap blocks allocated and not yet freed, by every thread. Compare before and after an operation:
// equal means the operation freed what it allocated. alloc_counter.cc counts malloc & co. minus
// free; alloc_counter_sanitizer.cc the sanitizer allocator's hooks, exact under ASan; TSan's malloc
// hook misses some allocations whose frees its free hook reports, so there the count drifts down
// (use live_heap_bytes, exact there).
int64_t live_heap_blocks();
// The bytes of those blocks (plain builds: malloc_usable_size; sanitizers: the allocator's count of
// bytes in use).
int64_t live_heap_bytes();

// Whether this build can make an allocation fail: plain builds (alloc_counter.cc) and ASan
// (alloc_faults_sanitizer.cc, which replaces malloc and operator new over ASan's); not TSan, whose
// operator new cannot be replaced (its runtime defines it strongly).
bool allocation_faults_available();
// Heap allocations (malloc, calloc, realloc, the aligned ones, operator new through them) the
// calling thread has made since it started. Only the calling thread's: a session's workers and
// a sanitizer's threads cannot shift the count.
uint64_t thread_allocations();
// Arms a failure of the calling thread's nth heap allocation from now on (n >= 1): it returns null
// with errno ENOMEM (posix_memalign: ENOMEM), so operator new throws std::bad_alloc. With
// `and_after`, every later allocation of this thread fails too, until disarmed.
void fail_nth_allocation(uint64_t n, bool and_after = false);
// Disarms the calling thread's failure; true when it happened (the nth allocation was reached).
bool disarm_allocation_failure();

}  // namespace dvo_test
