// The arena planner: placements never overlap in time and space, and hand-checked cases.
#include <gtest/gtest.h>

#include <random>

#include "memory_plan.h"

namespace dvo {
namespace {

void touch(MemoryPlan& p, std::initializer_list<Buffer> b) { p.record_op(b.begin(), b.size()); }

TEST(MemoryPlan, ChainReusesMemory) {
  // a -> b -> c: a and c never live together, so c takes a's place.
  MemoryPlan p;
  const Buffer a = p.add_scratch(1000, "a"), b = p.add_scratch(2000, "b"), c = p.add_scratch(1000, "c");
  touch(p, {a});
  touch(p, {a, b});
  touch(p, {b, c});
  p.finalize();
  EXPECT_EQ(p.lower_bound_bytes(), align_up(1000) + align_up(2000));
  EXPECT_EQ(p.arena_bytes(), p.lower_bound_bytes());
  EXPECT_EQ(p.offset(a), p.offset(c));
  EXPECT_NE(p.offset(a), p.offset(b));
}

TEST(MemoryPlan, PersistentBuffersComeFirstAndStay) {
  MemoryPlan p;
  const Buffer keep = p.add_persistent(100, "keep");
  const Buffer x = p.add_scratch(64, "x"), y = p.add_scratch(64, "y");
  touch(p, {x});
  touch(p, {y});
  p.finalize();
  EXPECT_EQ(p.offset(keep), 0u);
  EXPECT_EQ(p.persistent_bytes(), 128u);
  EXPECT_EQ(p.offset(x), 128u);
  EXPECT_EQ(p.offset(y), 128u);
  EXPECT_EQ(p.arena_bytes(), 192u);
  EXPECT_EQ(p.lower_bound_bytes(), 192u);
}

TEST(MemoryPlan, RandomLifetimesNeverCollide) {
  std::mt19937 rng(7);
  for (int trial = 0; trial < 50; ++trial) {
    MemoryPlan p;
    std::vector<Buffer> bufs;
    const int n = 5 + static_cast<int>(rng() % 40);
    for (int i = 0; i < n; ++i) bufs.push_back(p.add_scratch(1 + rng() % 5000, "b"));
    const int steps = 10 + static_cast<int>(rng() % 50);
    for (int s = 0; s < steps; ++s) {
      std::vector<Buffer> used;
      for (int k = 0; k < 3; ++k) used.push_back(bufs[rng() % bufs.size()]);
      p.record_op(used.data(), used.size());
    }
    p.finalize();
    const auto& e = p.entries();
    for (std::size_t i = 0; i < e.size(); ++i) {
      if (e[i].first < 0) continue;
      EXPECT_EQ(e[i].offset % kArenaAlignment, 0u);
      EXPECT_LE(e[i].offset + e[i].bytes, p.arena_bytes());
      for (std::size_t j = i + 1; j < e.size(); ++j) {
        if (e[j].first < 0) continue;
        const bool time = e[i].first <= e[j].last && e[j].first <= e[i].last;
        const bool space = e[i].offset < e[j].offset + e[j].bytes && e[j].offset < e[i].offset + e[i].bytes;
        EXPECT_FALSE(time && space) << "trial " << trial << " buffers " << i << " and " << j;
      }
    }
    EXPECT_GE(p.arena_bytes(), p.lower_bound_bytes());
  }
}

}  // namespace
}  // namespace dvo
