#include "thread_pool.h"

#include <algorithm>
#include <system_error>

#include "errors.h"

namespace dvo {
namespace {
// Spin this many polls before sleeping: ops in a frame follow each other within microseconds,
// and a condition-variable wake-up costs tens of them.
constexpr int kSpinPolls = 20000;
}  // namespace

ThreadPool::ThreadPool(int num_threads) : num_threads_(std::max(1, num_threads)) {
  start_status_ = start_workers();
  if (start_status_ != DVO_OK) num_threads_ = 1;  // every worker joined: the caller runs it all
}

dvo_status ThreadPool::create(int num_threads, std::unique_ptr<ThreadPool>* out) {
  DVO_RETURN_IF_ERROR(catch_alloc_failure("the thread pool", [&] {
    *out = std::make_unique<ThreadPool>(num_threads);
    return DVO_OK;
  }));
  const dvo_status s = (*out)->start_status();
  if (s != DVO_OK) out->reset();  // the message is the constructor's
  return s;
}

dvo_status ThreadPool::start_workers() {
  const int wanted = num_threads_ - 1;
#if DVO_HAS_EXCEPTIONS
  try {
    workers_.reserve(static_cast<std::size_t>(wanted));
    for (int t = 1; t < num_threads_; ++t) workers_.emplace_back(&ThreadPool::worker_main, this, t);
  } catch (const std::system_error& e) {
    // pthread_create failed (EAGAIN: a thread limit or no memory for the stack).
    const int started = static_cast<int>(workers_.size());
    stop_workers();
    return fail(DVO_ERROR_OUT_OF_MEMORY,
                "cannot start worker thread %d of %d (num_threads = %d): %s; %d started and joined again; "
                "fewer threads (num_threads = 1 starts none) may fit",
                started + 1, wanted, num_threads_, e.what(), started);
  } catch (const std::bad_alloc&) {
    const int started = static_cast<int>(workers_.size());
    stop_workers();
    return fail(DVO_ERROR_OUT_OF_MEMORY,
                "out of memory: cannot allocate worker thread %d of %d (num_threads = %d); %d started and "
                "joined again",
                started + 1, wanted, num_threads_, started);
  }
#else
  workers_.reserve(static_cast<std::size_t>(wanted));
  for (int t = 1; t < num_threads_; ++t) workers_.emplace_back(&ThreadPool::worker_main, this, t);
#endif
  return DVO_OK;
}

void ThreadPool::stop_workers() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_.store(true, std::memory_order_release);
    generation_.fetch_add(1, std::memory_order_acq_rel);
  }
  wake_.notify_all();
  for (auto& w : workers_) w.join();
  workers_.clear();
}

ThreadPool::~ThreadPool() { stop_workers(); }

void ThreadPool::run_chunks(int thread) {
  for (;;) {
    const int begin = next_.fetch_add(chunk_, std::memory_order_relaxed);
    if (begin >= n_) break;
    fn_(ctx_, begin, std::min(n_, begin + chunk_), thread);
  }
}

void ThreadPool::parallel_for(int n, int grain, RangeFn fn, void* ctx) {
  if (n <= 0) return;
  grain = std::max(1, grain);
  if (num_threads_ == 1 || n <= grain) {
    fn(ctx, 0, n, 0);
    return;
  }
  fn_ = fn;
  ctx_ = ctx;
  n_ = n;
  // A few chunks per thread balances uneven rows without much contention on next_.
  chunk_ = std::max(grain, (n + 4 * num_threads_ - 1) / (4 * num_threads_));
  next_.store(0, std::memory_order_relaxed);
  pending_.store(num_threads_ - 1, std::memory_order_relaxed);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    generation_.fetch_add(1, std::memory_order_acq_rel);
  }
  wake_.notify_all();
  run_chunks(0);
  for (int i = 0; i < kSpinPolls; ++i)
    if (pending_.load(std::memory_order_acquire) == 0) return;
  std::unique_lock<std::mutex> lock(mutex_);
  done_.wait(lock, [&] { return pending_.load(std::memory_order_acquire) == 0; });
}

void ThreadPool::worker_main(int thread) {
  uint64_t seen = 0;
  for (;;) {
    bool woke = false;
    for (int i = 0; i < kSpinPolls && !woke; ++i) woke = generation_.load(std::memory_order_acquire) != seen;
    if (!woke) {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&] { return generation_.load(std::memory_order_acquire) != seen; });
    }
    seen = generation_.load(std::memory_order_acquire);
    if (stop_.load(std::memory_order_acquire)) return;
    run_chunks(thread);
    if (pending_.fetch_sub(1, std::memory_order_acq_rel) == 1) {
      std::lock_guard<std::mutex> lock(mutex_);
      done_.notify_one();
    }
  }
}

}  // namespace dvo
