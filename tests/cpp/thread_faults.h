// Injected thread-creation failures: the test binary interposes pthread_create (std::thread calls
// it) and can make one call fail, as a thread limit does (EAGAIN: RLIMIT_NPROC, threads-max, no
// memory for the stack). tests/cpp/thread_faults.cc; used by tests/cpp/test_faults.cc.
#pragma once

#include <cerrno>

namespace dvo_test {

// pthread_create calls in this process so far (any thread, failed ones included).
int thread_creations();
// Arms a failure of the nth pthread_create call from now (n >= 1, any thread): it returns `error`
// and starts nothing.
void fail_nth_thread_creation(int n, int error = EAGAIN);
// Disarms; true when the armed failure happened.
bool disarm_thread_creation_failure();

}  // namespace dvo_test
