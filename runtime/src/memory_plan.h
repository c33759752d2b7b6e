// The arena plan (TFLite Micro style): every buffer a frame needs is declared with its size, the
// frame's ops are recorded in order with the buffers they touch, and each scratch buffer lives
// from its first to its last use. Buffers are then placed greedily, largest first, at the lowest
// offset that overlaps no buffer alive at the same time. The plan is computed once, before the
// first frame; running a frame only turns buffer ids into arena pointers.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace dvo {

constexpr std::size_t kArenaAlignment = 64;

inline std::size_t align_up(std::size_t n, std::size_t a = kArenaAlignment) {
  return (n + a - 1) / a * a;
}

struct Buffer {
  int id = -1;
};

class MemoryPlan {
 public:
  // The largest buffer: 2^31 - 1 four-byte elements, because kernels and ops index rows, columns
  // and ranges with int. With every buffer below it (8 GiB) and fewer than 2^12 buffers (about 20
  // per block, at most 512 blocks, plus the heads) every sum finalize() forms stays below 2^48 on
  // a 64-bit size_t: placement cannot wrap. An arena that is merely too big for the device is
  // reported by dvo_session_create as OUT_OF_MEMORY.
  static constexpr std::size_t kMaxBufferBytes = std::size_t(INT32_MAX) * 4;

  // Persistent buffers (the token cache, outputs, tables) live for the whole session.
  Buffer add_persistent(std::size_t bytes, const char* name);
  // Scratch buffers live from the first to the last op that touches them.
  Buffer add_scratch(std::size_t bytes, const char* name);
  // False when a buffer was refused (above kMaxBufferBytes): error() names it. The refused
  // buffer is planned with no bytes, so planning can finish and be reported.
  bool ok() const { return error_.empty(); }
  const std::string& error() const { return error_; }
  // Records one op, at the next step, touching `buffers`.
  void record_op(const Buffer* buffers, std::size_t count);
  // Places every buffer; after this, offset() and the sizes below are valid.
  void finalize();

  std::size_t offset(Buffer b) const { return entries_[static_cast<std::size_t>(b.id)].offset; }
  int num_buffers() const { return static_cast<int>(entries_.size()); }
  int num_persistent() const { return num_persistent_; }
  int num_steps() const { return steps_; }
  std::size_t arena_bytes() const { return arena_bytes_; }
  std::size_t persistent_bytes() const { return persistent_bytes_; }
  // Peak over steps of the bytes alive at once: no placement can use less.
  std::size_t lower_bound_bytes() const { return lower_bound_bytes_; }

  struct Entry {
    const char* name;
    std::size_t bytes;  // aligned
    bool persistent;
    int first = -1, last = -1;
    std::size_t offset = 0;
  };
  const std::vector<Entry>& entries() const { return entries_; }

 private:
  Buffer add(std::size_t bytes, bool persistent, const char* name);

  std::vector<Entry> entries_;
  std::string error_;
  int num_persistent_ = 0;
  int steps_ = 0;
  std::size_t arena_bytes_ = 0, persistent_bytes_ = 0, lower_bound_bytes_ = 0;
};

}  // namespace dvo
