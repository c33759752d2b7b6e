// Counts heap allocations made by any thread while counting is on. The test binary interposes
// malloc and friends (operator new goes through malloc in libstdc++), forwarding to glibc.
#pragma once

#include <cstdint>

namespace dvo_test {

void start_counting_allocations();
// Returns the allocations since start and stops counting.
uint64_t stop_counting_allocations();

}  // namespace dvo_test
