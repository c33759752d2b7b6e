// A fixed pool of worker threads for one session. The caller's thread takes part, so a pool of
// N uses N-1 workers, and a pool of 1 creates no thread at all. parallel_for never allocates:
// the job is a function pointer plus a context pointer, not a std::function.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <thread>
#include <vector>

namespace dvo {

class ThreadPool {
 public:
  using RangeFn = void (*)(void* ctx, int begin, int end, int thread);

  explicit ThreadPool(int num_threads);
  ~ThreadPool();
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
  void worker_main(int thread);
  void run_chunks(int thread);

  int num_threads_;
  std::vector<std::thread> workers_;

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
