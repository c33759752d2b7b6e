// One frame's program runs twice in a session's life with the same code: once at creation in
// planning mode, where each op only records which buffers it touches (to size and place the
// arena), and then for every frame in running mode, where the same ops execute on arena memory.
// Because both come from one function, the plan cannot drift from what runs.
//
// Lifetimes come from what each op declares, so an op that touched a buffer it did not declare
// could read memory the plan gave to another buffer. Running mode therefore checks every buffer
// an op's body asks for against its declaration (a few comparisons per op, not per element) and
// the frame is refused (check_frame) when one was missing.
#pragma once

#include <atomic>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <utility>

#include "dvo/kernels/float_ops.h"
#include "memory_plan.h"
#include "thread_pool.h"

namespace dvo {

class ExecContext {
 public:
  // Planning: buffers are declared in `plan`, ops recorded, nothing runs.
  ExecContext(MemoryPlan* plan, int num_threads)
      : plan_(plan), num_threads_(num_threads) {}
  // Running: ids are handed out in the same order as in planning, ops execute.
  ExecContext(const MemoryPlan* plan, uint8_t* arena, ThreadPool* pool)
      : const_plan_(plan), arena_(arena), pool_(pool), num_threads_(pool->size()),
        next_id_(plan->num_persistent()) {}

  bool planning() const { return plan_ != nullptr; }
  int num_threads() const { return num_threads_; }
  ThreadPool& pool() const { return *pool_; }

  // A scratch buffer of `floats` float32 values (or the same bytes of another type).
  Buffer scratch(std::size_t floats, const char* name) {
    if (plan_) {
      const bool wraps = floats > std::numeric_limits<std::size_t>::max() / sizeof(float);
      return plan_->add_scratch(wraps ? std::numeric_limits<std::size_t>::max() : floats * sizeof(float), name);
    }
    return Buffer{next_id_++};
  }

  float* f32(Buffer b) const { return as<float>(b); }
  template <typename T>
  T* as(Buffer b) const {
    if (planning()) return nullptr;
    if (op_uses_ && !declared(b)) note_undeclared(b);
    return reinterpret_cast<T*>(arena_ + const_plan_->offset(b));
  }

  // Records (planning) or runs (running) one op touching `uses`.
  template <typename F>
  void op(std::initializer_list<Buffer> uses, F&& fn) {
    op(uses.begin(), uses.size(), std::forward<F>(fn));
  }
  // The same for an op whose buffers are counted at run time (`uses` stays valid during the op).
  template <typename F>
  void op(const Buffer* uses, std::size_t count, F&& fn) {
    if (plan_) {
      plan_->record_op(uses, count);
      return;
    }
    const Buffer* outer = op_uses_;
    const std::size_t outer_count = op_uses_count_;
    op_uses_ = uses;
    op_uses_count_ = count;
    fn();
    op_uses_ = outer;
    op_uses_count_ = outer_count;
  }

  // Per-thread scratch for the kernels (activation quantisation, fp16 widening): a persistent
  // buffer of num_threads slices of `bytes_per_thread`.
  void set_kernel_scratch(Buffer b, std::size_t bytes_per_thread) {
    kernel_scratch_ = b;
    kernel_scratch_bytes_ = bytes_per_thread;
  }
  void* kernel_scratch(int thread) const {
    if (planning() || kernel_scratch_.id < 0) return nullptr;
    return arena_ + const_plan_->offset(kernel_scratch_) + std::size_t(thread) * kernel_scratch_bytes_;
  }

  // The float ops (attention, LayerNorm, GELU) of the model's kernel family; the reference
  // table until the session sets it. Planning needs it too: it sizes the attention scratch.
  void set_float_ops(const kernels::FloatOps* ops) { float_ops_ = ops; }
  const kernels::FloatOps& float_ops() const { return *float_ops_; }

  // Running mode: true when the frame declared exactly the planned buffers and every op touched
  // only buffers it declared.
  bool consistent() const {
    return planning() || (next_id_ == const_plan_->num_buffers() && undeclared_.load() < 0);
  }
  // The buffer an op touched without declaring it (the first one), or -1.
  int undeclared_buffer() const { return undeclared_.load(); }

 private:
  MemoryPlan* plan_ = nullptr;
  const MemoryPlan* const_plan_ = nullptr;
  uint8_t* arena_ = nullptr;
  ThreadPool* pool_ = nullptr;
  bool declared(Buffer b) const {
    for (std::size_t i = 0; i < op_uses_count_; ++i)
      if (op_uses_[i].id == b.id) return true;
    return false;
  }
  // Called from the op's worker threads too: the first undeclared buffer wins.
  void note_undeclared(Buffer b) const {
    int none = -1;
    undeclared_.compare_exchange_strong(none, b.id);
  }

  int num_threads_ = 1;
  int next_id_ = 0;
  const Buffer* op_uses_ = nullptr;  // the running op's declared buffers
  std::size_t op_uses_count_ = 0;
  mutable std::atomic<int> undeclared_{-1};
  Buffer kernel_scratch_;
  std::size_t kernel_scratch_bytes_ = 0;
  const kernels::FloatOps* float_ops_ = &kernels::float_ops(kernels::Family::kReference);
};

}  // namespace dvo
