// A fixed pool of worker threads for one session. The caller's thread takes part, so a pool of
// N uses N-1 workers, and a pool of 1 creates no thread at all. parallel_for never allocates:
// the job is a function pointer plus a context pointer, not a std::function.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "dvo/dvo.h"

namespace dvo {

class ThreadPool {
 public:
  using RangeFn = void (*)(void* ctx, int begin, int end, int thread);

  // Starts num_threads - 1 workers into *out. A worker that cannot be started (pthread_create
  // fails: thread limit, no memory for its stack; std::thread throws) is DVO_ERROR_OUT_OF_MEMORY,
  // the message naming the thread and the system's reason; the workers already started are
  // stopped and joined first, so nothing is left running. (DVO_CORE_NO_EXCEPTIONS builds abort.)
  static dvo_status create(int num_threads, std::unique_ptr<ThreadPool>* out);

  // Starts the workers; when one cannot be started, the pool joins those it started and runs
  // everything on the caller's thread (size() == 1), and start_status() says why.
  explicit ThreadPool(int num_threads);
  ~ThreadPool();
  dvo_status start_status() const { return start_status_; }
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return num_threads_; }

  // Calls fn on disjoint sub-ranges covering [0, n), each at least `grain` long (but the last),
  // and returns when all are done. `thread` in [0, size()) identifies the executing thread,
  // for per-thread scratch.
  void parallel_for(int n, int grain, RangeFn fn, void* ctx);

  template <typename F>
  void parallel_for(int n, int grain, F&& f) {
    parallel_for(
        n, grain,
        [](void* c, int b, int e, int t) { (*static_cast<F*>(c))(b, e, t); },
        const_cast<void*>(static_cast<const void*>(&f)));
  }

 private:
  dvo_status start_workers();
  void stop_workers();
  void worker_main(int thread);
  void run_chunks(int thread);

  int num_threads_;
  std::vector<std::thread> workers_;
  dvo_status start_status_ = DVO_OK;

  // The current job; written by the caller before `generation_` is bumped.
  RangeFn fn_ = nullptr;
  void* ctx_ = nullptr;
  int n_ = 0;
  int chunk_ = 1;
  std::atomic<int> next_{0};
  std::atomic<int> pending_{0};

  std::atomic<uint64_t> generation_{0};
  std::atomic<bool> stop_{false};
  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable done_;
};

}  // namespace dvo
