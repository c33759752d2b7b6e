// The arena planner: placements never overlap in time and space, and hand-checked cases; its
// per-buffer bound; the running frame's check that ops touch only what they declared.
#include <gtest/gtest.h>

#include <cstdlib>
#include <random>

#include "exec_context.h"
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

TEST(MemoryPlan, RefusesABufferAboveTheElementBoundAndNamesIt) {
  MemoryPlan p;
  const Buffer fits = p.add_scratch(MemoryPlan::kMaxBufferBytes, "fits");
  EXPECT_TRUE(p.ok()) << p.error();
  const Buffer big = p.add_scratch(MemoryPlan::kMaxBufferBytes + 1, "too.big");
  const Buffer later = p.add_persistent(MemoryPlan::kMaxBufferBytes + 64, "later");
  ASSERT_FALSE(p.ok());
  EXPECT_NE(p.error().find("'too.big' needs 8589934589 bytes"), std::string::npos) << p.error();
  EXPECT_EQ(p.error().find("later"), std::string::npos) << "the first refusal is the one reported";
  // Refused buffers take no bytes, so the plan still finalises without wrapping.
  touch(p, {fits, big, later});
  p.finalize();
  EXPECT_EQ(p.arena_bytes(), align_up(MemoryPlan::kMaxBufferBytes));
  // Planning through an ExecContext: a float count whose byte size wraps size_t is refused too.
  MemoryPlan q;
  ExecContext planning(&q, 1);
  planning.scratch(std::size_t(-1) / 2, "wraps");
  EXPECT_FALSE(q.ok());
  EXPECT_NE(q.error().find("'wraps'"), std::string::npos) << q.error();
}

// A running frame: one op declares `a` and touches `b` as well (what a planning bug would do: `b`'s
// bytes may belong to a buffer alive at the same time). The context notices.
TEST(ExecContext, AnOpTouchingAnUndeclaredBufferIsReported) {
  MemoryPlan p;
  ExecContext planning(&p, 1);
  const Buffer a = planning.scratch(16, "a"), b = planning.scratch(16, "b");
  planning.op({a}, [] {});
  planning.op({b}, [] {});
  p.finalize();
  void* arena = std::aligned_alloc(kArenaAlignment, align_up(p.arena_bytes()));
  ThreadPool pool(2);
  {
    ExecContext run(&p, static_cast<uint8_t*>(arena), &pool);
    const Buffer ra = run.scratch(16, "a"), rb = run.scratch(16, "b");
    run.op({ra}, [&] { run.f32(ra)[0] = 1.0f; });
    run.op({rb}, [&] { run.f32(rb)[0] = 2.0f; });
    EXPECT_TRUE(run.consistent());
    EXPECT_EQ(run.undeclared_buffer(), -1);
    // Outside any op (results, tables) every buffer is reachable.
    EXPECT_EQ(run.f32(rb)[0], 2.0f);
    EXPECT_TRUE(run.consistent());
  }
  {
    ExecContext run(&p, static_cast<uint8_t*>(arena), &pool);
    const Buffer ra = run.scratch(16, "a"), rb = run.scratch(16, "b");
    run.op({ra}, [&] {
      // From the pool's threads, as kernels do.
      pool.parallel_for(2, 1, [&](int, int, int) { (void)run.f32(rb); });
    });
    run.op({rb}, [] {});
    EXPECT_FALSE(run.consistent());
    EXPECT_EQ(run.undeclared_buffer(), rb.id);
  }
  std::free(arena);
}

}  // namespace
}  // namespace dvo
