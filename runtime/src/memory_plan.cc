#include "memory_plan.h"

#include <algorithm>
#include <cstdio>

namespace dvo {

Buffer MemoryPlan::add(std::size_t bytes, bool persistent, const char* name) {
  if (bytes > kMaxBufferBytes) {
    if (error_.empty()) {
      char msg[256];
      std::snprintf(msg, sizeof(msg),
                    "the buffer '%s' needs %zu bytes (%zu four-byte elements), above this runtime's 2^31-1 "
                    "elements per buffer: the model's resolution or widths are too large",
                    name, bytes, bytes / 4);
      error_ = msg;
    }
    bytes = 0;
  }
  entries_.push_back(Entry{name, align_up(bytes), persistent});
  if (persistent) ++num_persistent_;
  return Buffer{static_cast<int>(entries_.size()) - 1};
}

Buffer MemoryPlan::add_persistent(std::size_t bytes, const char* name) { return add(bytes, true, name); }

Buffer MemoryPlan::add_scratch(std::size_t bytes, const char* name) { return add(bytes, false, name); }

void MemoryPlan::record_op(const Buffer* buffers, std::size_t count) {
  const int step = steps_++;
  for (std::size_t i = 0; i < count; ++i) {
    Entry& e = entries_[static_cast<std::size_t>(buffers[i].id)];
    if (e.first < 0) e.first = step;
    e.last = step;
  }
}

void MemoryPlan::finalize() {
  // Persistent buffers first, back to back.
  std::size_t cursor = 0;
  for (Entry& e : entries_) {
    if (!e.persistent) continue;
    e.offset = cursor;
    cursor += e.bytes;
  }
  persistent_bytes_ = cursor;

  // A scratch buffer declared but never touched by an op has no lifetime: give it none.
  std::vector<std::size_t> order;
  for (std::size_t i = 0; i < entries_.size(); ++i)
    if (!entries_[i].persistent && entries_[i].first >= 0) order.push_back(i);
  // Largest first, ties in declaration order. std::sort with the index as tie-break, not
  // std::stable_sort: that one allocates a temporary buffer and quietly sorts without it when the
  // allocation fails, and session creation reports every failed allocation (OUT_OF_MEMORY).
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return entries_[a].bytes != entries_[b].bytes ? entries_[a].bytes > entries_[b].bytes : a < b;
  });

  std::vector<std::size_t> placed;
  std::size_t scratch_end = 0;
  std::vector<std::pair<std::size_t, std::size_t>> busy;  // [offset, end) of overlapping buffers
  for (std::size_t idx : order) {
    Entry& e = entries_[idx];
    busy.clear();
    for (std::size_t j : placed) {
      const Entry& o = entries_[j];
      if (o.first <= e.last && e.first <= o.last) busy.emplace_back(o.offset, o.offset + o.bytes);
    }
    std::sort(busy.begin(), busy.end());
    std::size_t candidate = persistent_bytes_;
    for (const auto& [start, end] : busy) {
      if (candidate + e.bytes <= start) break;
      candidate = std::max(candidate, end);
    }
    e.offset = candidate;
    scratch_end = std::max(scratch_end, candidate + e.bytes);
    placed.push_back(idx);
  }
  arena_bytes_ = std::max(persistent_bytes_, scratch_end);

  std::vector<std::size_t> live(static_cast<std::size_t>(std::max(steps_, 1)), persistent_bytes_);
  for (const Entry& e : entries_)
    if (!e.persistent && e.first >= 0)
      for (int s = e.first; s <= e.last; ++s) live[static_cast<std::size_t>(s)] += e.bytes;
  lower_bound_bytes_ = *std::max_element(live.begin(), live.end());
}

}  // namespace dvo
