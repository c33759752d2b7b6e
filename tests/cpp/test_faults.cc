// Faults injected (docs/RELIABILITY.md, "Faults injected"): each fault a clear status, nothing
// leaked, the model still usable.
//
//   AllocationFaults  every heap allocation of dvo_model_open_file / _memory, dvo_session_arena_size
//                     and dvo_session_create made to fail, one at a time and with every later one
//                     failing too: DVO_ERROR_OUT_OF_MEMORY naming what, no live block left
//                     (alloc_counter.h; LSan in scripts/ci_sanitizers.sh), a later open / session
//                     with the same outputs as before
//   MappedFile        a model file truncated after open: SIGBUS (the documented promise); replaced
//                     by rename: the open model keeps the bytes it opened
//   ThreadFaults      a worker thread that cannot start (pthread_create EAGAIN, interposed by
//                     thread_faults.cc): OUT_OF_MEMORY naming the thread, the others joined
//   ManySessions      1,000 sessions created and destroyed on one model from 4 threads at once
//                     (DVO_FAULT_SESSIONS sets the count): no leak, no growth, reference outputs
//   BadOptions        bad numbers and pointers in the options: refused naming the field
#include <dirent.h>
#include <fcntl.h>
#include <malloc.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <climits>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <limits>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "alloc_counter.h"
#include "reliability_util.h"
#include "thread_faults.h"

#if defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(thread_sanitizer)
#define DVO_FAULTS_UNDER_SANITIZER 1
#endif
#endif
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define DVO_FAULTS_UNDER_SANITIZER 1
#endif

#if defined(__has_feature)
#if __has_feature(thread_sanitizer)
#define DVO_FAULTS_UNDER_TSAN 1
#endif
#endif
#if defined(__SANITIZE_THREAD__)
#define DVO_FAULTS_UNDER_TSAN 1
#endif

namespace dvo_test {
namespace {

// The leak check where threads come and go: live heap blocks, exact in plain and ASan builds; under
// TSan, whose malloc hook misses some of the allocations its free hook then reports (the block count
// drifts down with nothing leaked), the allocator's own count of live bytes, exact there.
int64_t live_heap() {
#ifdef DVO_FAULTS_UNDER_TSAN
  return live_heap_bytes();
#else
  return live_heap_blocks();
#endif
}

// ---- models, frames, reference outputs ---------------------------------------------------------

// A model of the fault tests: a golden one (frames of the golden set) or a zoo one (its own size:
// synthetic frames).
struct FaultModel {
  std::string name, path;
};

FaultModel golden_model(const char* name) { return {name, golden_case(name).model_path}; }
FaultModel zoo_int8_model() {
  return {"crocodvo-small-trained-int8", std::string(DVO_GOLDEN_DIR) + "/../../models/zoo/crocodvo-small-trained-int8.dvo"};
}

// Two frames at the model's resolution: the golden set's first two, or noise and a checkerboard.
std::vector<std::vector<uint8_t>> frames_for(const dvo_model_info& info) {
  if (info.width == golden().width && info.height == golden().height) return {golden().frames[0], golden().frames[1]};
  return {make_image(Pattern::kNoise, info.width, info.height, 7), make_image(Pattern::kChecker, info.width, info.height)};
}

dvo_model_info info_of(const dvo_model* m) {
  dvo_model_info info;
  std::memset(&info, 0, sizeof(info));
  EXPECT_EQ(dvo_model_get_info(m, &info), DVO_OK);
  return info;
}

// Intrinsics a camera could have at the model's resolution: 0.8 W focal, the principal point in the
// middle. self_check and pose_refine on.
dvo_session_options geometry_options(const dvo_model_info& info, int threads = 2) {
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = threads;
  o.self_check = 1;
  o.pose_refine = 1;
  o.fx = o.fy = 0.8f * info.width;
  o.cx = 0.5f * info.width - 0.5f;
  o.cy = 0.5f * info.height - 0.5f;
  return o;
}

// The outputs of a fresh session with `o` on the model's two frames (empty if something failed).
std::vector<FrameOutput> stream_outputs(const dvo_model* m, const dvo_session_options& o) {
  const dvo_model_info info = info_of(m);
  const auto frames = frames_for(info);
  std::vector<FrameOutput> out;
  SessionHandle s;
  if (dvo_session_create(m, &o, &s.s) != DVO_OK) {
    ADD_FAILURE() << "session: " << dvo_last_error();
    return out;
  }
  for (const auto& f : frames) {
    const dvo_image img = image_of(f, info.width, info.height);
    dvo_frame_result r;
    if (dvo_session_push_frame(s.s, &img, &r) != DVO_OK) {
      ADD_FAILURE() << "frame: " << dvo_last_error();
      return {};
    }
    out.push_back(capture_output(r));
  }
  return out;
}

bool same_outputs(const std::vector<FrameOutput>& a, const std::vector<FrameOutput>& b) {
  if (a.size() != b.size() || a.empty()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (!same_bits(a[i], b[i])) return false;
  return true;
}

// ---- allocation failures -----------------------------------------------------------------------

#define SKIP_WITHOUT_ALLOCATION_FAULTS()                                                                  \
  do {                                                                                                    \
    if (!allocation_faults_available())                                                                   \
      GTEST_SKIP() << "this build cannot make an allocation fail (TSan's operator new is not replaceable; " \
                      "the plain and ASan builds run it)";                                                \
  } while (0)

// A core built with -fno-exceptions (DVO_CORE_NO_EXCEPTIONS, the firmware configuration of the
// Arm suite) cannot catch std::bad_alloc or std::system_error: a failed allocation or thread start
// at open or create ends in std::terminate there, as documented (docs/API.md).
#ifdef DVO_CORE_NO_EXCEPTIONS
#define SKIP_WITHOUT_CORE_EXCEPTIONS()                                                                   \
  GTEST_SKIP() << "the core is built with -fno-exceptions (DVO_CORE_NO_EXCEPTIONS): a failed allocation " \
                  "or thread start at open/create is not caught there (documented)"
#else
#define SKIP_WITHOUT_CORE_EXCEPTIONS() (void)0
#endif

// What a failing call left: its status, message, whether the armed failure fired, the change in
// live heap blocks, whether a handle came back.
struct FailedCall {
  dvo_status status;
  bool fired;
  int64_t leaked;
  bool handle;
  std::string message;
};

struct Sweep {
  uint64_t allocations = 0;  // what a successful call makes on this thread
  int failed_cleanly = 0;    // runs with the failure injected that met every expectation
  int runs = 0;
  std::set<std::string> messages;
};

// Makes every allocation `call` performs on this thread fail, N = 1 .. count one at a time, then
// N = 1 .. count with every later one failing as well; then checks N = count + 1 succeeds.
// `call` returns its status and whether it handed back a handle; `release` frees that handle.
Sweep fail_every_allocation(const std::string& what, const std::function<dvo_status(bool*)>& call,
                            const std::function<void()>& release) {
  Sweep sweep;
  bool handle = false;
  // Warm-up: one-time process state (cpuinfo's tables, a thread stack in glibc's cache) is made
  // here, not counted below.
  for (int i = 0; i < 2; ++i) {
    if (call(&handle) != DVO_OK) {
      ADD_FAILURE() << what << ": " << dvo_last_error();
      return sweep;
    }
    release();
  }
  const int64_t live0 = live_heap_blocks();
  const uint64_t a0 = thread_allocations();
  const dvo_status ok = call(&handle);
  sweep.allocations = thread_allocations() - a0;
  release();
  EXPECT_EQ(ok, DVO_OK) << what;
  EXPECT_EQ(live_heap_blocks(), live0) << what << ": a successful call and its release leave blocks behind";
  EXPECT_GT(sweep.allocations, 0u) << what;

  int reported = 0;
  for (int mode = 0; mode < 2; ++mode) {
    for (uint64_t n = 1; n <= sweep.allocations; ++n) {
      const int64_t before = live_heap_blocks();
      fail_nth_allocation(n, /*and_after=*/mode == 1);
      handle = false;
      const dvo_status s = call(&handle);
      const bool fired = disarm_allocation_failure();
      const int64_t leaked = live_heap_blocks() - before;
      // Nothing above allocated: the blocks counted are the call's alone.
      const FailedCall f{s, fired, leaked, handle, dvo_last_error()};
      if (f.handle) release();
      ++sweep.runs;
      const bool named = f.message.find("cannot allocate") != std::string::npos ||
                         f.message.find("cannot start worker thread") != std::string::npos;
      const bool clean = f.status == DVO_ERROR_OUT_OF_MEMORY && f.fired && f.leaked == 0 && !f.handle && named;
      if (clean) {
        ++sweep.failed_cleanly;
        sweep.messages.insert(f.message);
      } else if (reported++ < 5) {
        ADD_FAILURE() << what << ": allocation " << n << (mode ? " and every later one" : "") << " failing: "
                      << dvo_status_name(f.status) << " (fired " << f.fired << ", " << f.leaked
                      << " blocks leaked, handle " << f.handle << "): " << f.message;
      }
    }
  }
  EXPECT_EQ(sweep.failed_cleanly, sweep.runs) << what;
  // One past the count: nothing fails, the call succeeds.
  fail_nth_allocation(sweep.allocations + 1);
  const dvo_status past = call(&handle);
  EXPECT_FALSE(disarm_allocation_failure()) << what << ": it allocates more than the count measured";
  EXPECT_EQ(past, DVO_OK) << what << ": " << dvo_last_error();
  if (past == DVO_OK) release();
  std::printf("[faults] %s: %llu allocations, %d of %d injected failures OUT_OF_MEMORY with no block left\n",
              what.c_str(), static_cast<unsigned long long>(sweep.allocations), sweep.failed_cleanly, sweep.runs);
  int shown = 0;  // a few of the distinct messages
  for (const std::string& m : sweep.messages)
    if (shown++ < 6) std::printf("[faults]   \"%s\"\n", m.c_str());
  if (sweep.messages.size() > 6) std::printf("[faults]   ... %zu distinct messages\n", sweep.messages.size());
  return sweep;
}

void sweep_model(const FaultModel& fm) {
  SCOPED_TRACE(fm.name);
  const AlignedBytes bytes = read_file_aligned(fm.path);
  ASSERT_GT(bytes.size, 0u) << fm.path;
  dvo_model* m = nullptr;
  auto release = [&] {
    dvo_model_close(m);
    m = nullptr;
  };
  // The reference: what the model gives before any failure.
  ASSERT_EQ(dvo_model_open_file(fm.path.c_str(), &m), DVO_OK) << dvo_last_error();
  const dvo_session_options o = geometry_options(info_of(m));
  const std::vector<FrameOutput> want = stream_outputs(m, o);
  release();
  ASSERT_FALSE(want.empty());

  fail_every_allocation("dvo_model_open_file " + fm.name, [&](bool* h) {
    const dvo_status s = dvo_model_open_file(fm.path.c_str(), &m);
    *h = m != nullptr;
    return s;
  }, release);
  fail_every_allocation("dvo_model_open_memory " + fm.name, [&](bool* h) {
    const dvo_status s = dvo_model_open_memory(bytes.get(), bytes.size, &m);
    *h = m != nullptr;
    return s;
  }, release);

  // After every failure the file still opens into the same model.
  ASSERT_EQ(dvo_model_open_file(fm.path.c_str(), &m), DVO_OK) << dvo_last_error();
  EXPECT_TRUE(same_outputs(stream_outputs(m, o), want)) << "a model opened after the failed opens";

  dvo_arena_info arena;
  fail_every_allocation("dvo_session_arena_size " + fm.name, [&](bool* h) {
    *h = false;
    return dvo_session_arena_size(m, &o, &arena);
  }, [] {});
  dvo_session* s = nullptr;
  fail_every_allocation("dvo_session_create " + fm.name + " (2 threads, self_check, pose_refine)", [&](bool* h) {
    const dvo_status st = dvo_session_create(m, &o, &s);
    *h = s != nullptr;
    return st;
  }, [&] {
    dvo_session_destroy(s);
    s = nullptr;
  });
  // The model is untouched by the failed creates: a new session gives the same outputs.
  EXPECT_TRUE(same_outputs(stream_outputs(m, o), want)) << "a session created after the failed creates";
  release();
}

TEST(AllocationFaults, DptAdaptersRope) {
  SKIP_WITHOUT_ALLOCATION_FAULTS();
  SKIP_WITHOUT_CORE_EXCEPTIONS();
  sweep_model(golden_model("dvo_dpt_ad-rope"));
}

TEST(AllocationFaults, LinearHeadCosine) {
  SKIP_WITHOUT_ALLOCATION_FAULTS();
  SKIP_WITHOUT_CORE_EXCEPTIONS();
  sweep_model(golden_model("dvo-cosine"));
}

TEST(AllocationFaults, Int8Model) {
  SKIP_WITHOUT_ALLOCATION_FAULTS();
  SKIP_WITHOUT_CORE_EXCEPTIONS();
  sweep_model(zoo_int8_model());
}

// The frame path allocates nothing on the calling thread: with every allocation failing, frames
// still run and give the same outputs.
#ifdef DVO_CORE_NO_EXCEPTIONS
// What that build does instead (docs/API.md): nothing in the core catches, so a failed allocation
// at open reaches the caller's frame; from C (here: a noexcept caller, which has no handler either)
// that is std::terminate, SIGABRT, never a half-built model. A forked child, as for SIGBUS below.
[[noreturn]] void open_with_every_allocation_failing(const std::string& path) noexcept {
  signal(SIGABRT, SIG_DFL);
  const rlimit no_core = {0, 0};
  setrlimit(RLIMIT_CORE, &no_core);
  dvo_model* m = nullptr;
  fail_nth_allocation(1, /*and_after=*/true);
  dvo_model_open_file(path.c_str(), &m);
  _exit(0);
}

TEST(AllocationFaults, WithoutCoreExceptionsAFailedAllocationAtOpenAborts) {
  SKIP_WITHOUT_ALLOCATION_FAULTS();
  const std::string path = golden_case("dvo-cosine").model_path;
  std::fflush(nullptr);
  const pid_t child = fork();
  ASSERT_GE(child, 0) << std::strerror(errno);
  if (child == 0) open_with_every_allocation_failing(path);
  int status = 0;
  ASSERT_EQ(waitpid(child, &status, 0), child) << std::strerror(errno);
  EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGABRT)
      << (WIFSIGNALED(status) ? "killed by signal " + std::to_string(WTERMSIG(status))
                              : "exited with " + std::to_string(WEXITSTATUS(status)) + " (0: the open returned)");
}
#endif

TEST(AllocationFaults, FramesRunWithEveryAllocationFailing) {
  SKIP_WITHOUT_ALLOCATION_FAULTS();
  const FaultModel fm = golden_model("dvo_dpt_ad-rope");
  ModelHandle model;
  ASSERT_EQ(dvo_model_open_file(fm.path.c_str(), &model.m), DVO_OK);
  const dvo_model_info info = info_of(model.m);
  const dvo_session_options o = geometry_options(info);
  const std::vector<FrameOutput> want = stream_outputs(model.m, o);
  const auto frames = frames_for(info);
  SessionHandle s;
  ASSERT_EQ(dvo_session_create(model.m, &o, &s.s), DVO_OK);
  std::vector<FrameOutput> got(frames.size());
  for (std::size_t i = 0; i < frames.size(); ++i) got[i].depth.resize(want[i].depth.size());  // no allocation below
  bool all_ok = true;
  const dvo_image bad{frames[0].data(), info.width + 1, info.height, 3 * info.width};
  dvo_frame_result r;
  fail_nth_allocation(1, /*and_after=*/true);
  all_ok &= dvo_session_push_frame(s.s, &bad, &r) == DVO_ERROR_INVALID_ARGUMENT;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    const dvo_image img = image_of(frames[i], info.width, info.height);
    all_ok &= dvo_session_push_frame(s.s, &img, &r) == DVO_OK;
    capture_into(r, &got[i]);
  }
  const bool fired = disarm_allocation_failure();
  EXPECT_TRUE(all_ok) << dvo_last_error();
  EXPECT_FALSE(fired) << "push_frame allocated on the calling thread";
  EXPECT_TRUE(same_outputs(got, want));
}

// ---- the mapped file ---------------------------------------------------------------------------

std::string temp_dir() {
  const char* t = std::getenv("TMPDIR");
  return t && *t ? t : "/tmp";
}

// A private copy of `src` (a unique name in TMPDIR); "" on failure.
std::string temp_copy(const std::string& src, const char* tag) {
  std::string path = temp_dir() + "/dvo-faults-" + tag + "-XXXXXX";
  const int fd = mkstemp(&path[0]);
  if (fd < 0) return "";
  const std::vector<uint8_t> bytes = read_file(src);
  const bool ok = ::write(fd, bytes.data(), bytes.size()) == static_cast<ssize_t>(bytes.size());
  ::close(fd);
  if (!ok) {
    ::unlink(path.c_str());
    return "";
  }
  return path;
}

// Opens a private copy of `src`, truncates it to nothing under the open model and pushes a frame;
// exits 0 only if that frame returned (the forked child of the test below).
[[noreturn]] void truncate_under_open_model(const std::string& src) {
  // The default action, not a sanitizer's report: the promise is the signal itself. No core file.
  signal(SIGBUS, SIG_DFL);
  const rlimit no_core = {0, 0};
  setrlimit(RLIMIT_CORE, &no_core);
  const std::string path = temp_copy(src, "truncated");
  // The reference family reads every weight in place from the mapping (a SIMD family packs a
  // plain file's layers, and copies its small tensors, at open: no frame would touch the file).
  dvo_model_options mo = dvo_model_default_options();
  mo.kernels = DVO_KERNELS_REFERENCE;
  dvo_model* m = nullptr;
  if (path.empty() || dvo_model_open_file_ex(path.c_str(), &mo, &m) != DVO_OK) _exit(2);
  // Keep a descriptor and remove the name: the dying child leaves no file behind.
  const int fd = ::open(path.c_str(), O_RDWR);
  ::unlink(path.c_str());
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = 1;
  dvo_session* s = nullptr;
  if (fd < 0 || dvo_session_create(m, &o, &s) != DVO_OK) _exit(3);
  if (::ftruncate(fd, 0) != 0) _exit(4);
  const dvo_image img = image_of(golden().frames[0], golden().width, golden().height);
  dvo_frame_result r;
  dvo_session_push_frame(s, &img, &r);
  _exit(0);  // not reached: the weights' pages are gone
}

// The promise (docs/API.md, dvo_model_open_file): the file is mapped, not copied; truncating it
// while the model is open makes the next read of a lost page SIGBUS. The test truncates the file
// under an open model and pushes a frame: the process dies of SIGBUS, as documented. A plain fork,
// not a gtest death test: that one re-executes the binary, which qemu-user (the Arm suite) cannot.
TEST(MappedFile, TruncatedAfterOpenIsSigbus) {
  const std::string src = golden_case("dvo_dpt_ad-rope").model_path;
  std::fflush(nullptr);
  const pid_t child = fork();
  ASSERT_GE(child, 0) << std::strerror(errno);
  if (child == 0) truncate_under_open_model(src);
  int status = 0;
  ASSERT_EQ(waitpid(child, &status, 0), child) << std::strerror(errno);
  EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGBUS)
      << (WIFSIGNALED(status) ? "killed by signal " + std::to_string(WTERMSIG(status))
                              : "exited with " + std::to_string(WEXITSTATUS(status)) +
                                    " (0: the frame ran; 2-4: setting up failed)");
}

// What to do instead: replace a model file by rename. The open model keeps the inode it mapped;
// its sessions go on with the same outputs, and a new open reads the new file.
TEST(MappedFile, ReplacedByRenameKeepsTheOpenedBytes) {
  const FaultModel a = golden_model("dvo_dpt_ad-rope"), b = golden_model("dvo-cosine");
  const std::string path = temp_copy(a.path, "renamed");
  ASSERT_FALSE(path.empty());
  ModelHandle model;
  ASSERT_EQ(dvo_model_open_file(path.c_str(), &model.m), DVO_OK);
  dvo_session_options o = dvo_session_default_options();
  const std::vector<FrameOutput> before = stream_outputs(model.m, o);
  SessionHandle s;
  ASSERT_EQ(dvo_session_create(model.m, &o, &s.s), DVO_OK);

  const std::string next = temp_copy(b.path, "next");
  ASSERT_FALSE(next.empty());
  ASSERT_EQ(::rename(next.c_str(), path.c_str()), 0);

  std::vector<FrameOutput> after;
  for (const auto& f : frames_for(info_of(model.m))) {
    const dvo_image img = image_of(f, golden().width, golden().height);
    dvo_frame_result r;
    ASSERT_EQ(dvo_session_push_frame(s.s, &img, &r), DVO_OK);
    after.push_back(capture_output(r));
  }
  EXPECT_TRUE(same_outputs(after, before)) << "the running session";
  EXPECT_TRUE(same_outputs(stream_outputs(model.m, o), before)) << "a session created after the rename";
  ModelHandle reopened;
  ASSERT_EQ(dvo_model_open_file(path.c_str(), &reopened.m), DVO_OK);
  EXPECT_EQ(info_of(reopened.m).dpt, 0) << "a new open reads the new file (dvo-cosine, linear head)";
  EXPECT_EQ(info_of(model.m).dpt, 1);
  ::unlink(path.c_str());
}

// ---- thread creation ---------------------------------------------------------------------------

int count_threads() {
  int n = 0;
  DIR* d = opendir("/proc/self/task");
  if (!d) return -1;
  while (dirent* e = readdir(d))
    if (e->d_name[0] != '.') ++n;
  closedir(d);
  return n;
}

// The thread count once two reads 20 ms apart agree (a joined thread's entry may linger a moment).
int settled_thread_count() {
  int last = count_threads();
  for (int i = 0; i < 100; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    const int now = count_threads();
    if (now == last) return now;
    last = now;
  }
  return last;
}

TEST(ThreadFaults, AWorkerThatCannotStartIsOutOfMemoryWithTheOthersJoined) {
  SKIP_WITHOUT_CORE_EXCEPTIONS();
  const FaultModel fm = golden_model("dvo_dpt_ad-cosine");
  ModelHandle model;
  ASSERT_EQ(dvo_model_open_file(fm.path.c_str(), &model.m), DVO_OK);
  const dvo_model_info info = info_of(model.m);
  // TSan starts a helper thread at the process's first pthread_create: let it start before counting.
  std::thread([] {}).join();
  const std::vector<FrameOutput> want = stream_outputs(model.m, geometry_options(info, 1));
  ASSERT_FALSE(want.empty());
  const int threads_before = settled_thread_count();
  int cases = 0;
  for (int threads : {2, 3, 8}) {
    const dvo_session_options o = geometry_options(info, threads);
    {  // warm-up: glibc caches the stacks of joined threads
      SessionHandle s;
      ASSERT_EQ(dvo_session_create(model.m, &o, &s.s), DVO_OK);
    }
    for (int k = 1; k < threads; ++k) {
      SCOPED_TRACE("num_threads " + std::to_string(threads) + ", worker " + std::to_string(k) + " fails");
      const int64_t live = live_heap();
      dvo_session* s = nullptr;
      fail_nth_thread_creation(k, EAGAIN);
      const dvo_status st = dvo_session_create(model.m, &o, &s);
      const bool fired = disarm_thread_creation_failure();
      const int64_t leaked = live_heap() - live;  // before the message's own copy below
      const std::string message = dvo_last_error();
      EXPECT_TRUE(fired);
      EXPECT_EQ(st, DVO_ERROR_OUT_OF_MEMORY) << message;
      EXPECT_EQ(s, nullptr);
      dvo_session_destroy(s);
      const std::string want_text = "cannot start worker thread " + std::to_string(k) + " of " + std::to_string(threads - 1);
      EXPECT_NE(message.find(want_text), std::string::npos) << message;
      EXPECT_NE(message.find(std::strerror(EAGAIN)), std::string::npos) << message;
      EXPECT_NE(message.find(std::to_string(k - 1) + " started and joined again"), std::string::npos) << message;
      EXPECT_EQ(leaked, 0) << "live heap left by the failed create";
      EXPECT_EQ(settled_thread_count(), threads_before) << "a worker of the failed session still runs";
      if (k == 1 && threads == 8) std::printf("[faults] \"%s\"\n", message.c_str());
      ++cases;
    }
    // The model is as it was: a session with these threads starts and gives the reference outputs.
    EXPECT_TRUE(same_outputs(stream_outputs(model.m, o), want)) << threads << " threads";
  }
  std::printf("[faults] thread creation: %d failed creates, each OUT_OF_MEMORY, workers joined, 0 blocks left\n",
              cases);
}

// ---- many sessions, many threads ---------------------------------------------------------------

int fault_sessions() {
  const char* env = std::getenv("DVO_FAULT_SESSIONS");
  const int n = env ? std::atoi(env) : 1000;
  return n >= 8 ? n : 8;
}

TEST(ManySessions, CreatedAndDestroyedOnOneModelFromFourThreads) {
  constexpr int kThreads = 4;
  const int total = fault_sessions();
  const int per_thread = total / kThreads;
  ModelHandle model;
  ASSERT_EQ(dvo_model_open_file(golden_case("dvo-cosine").model_path.c_str(), &model.m), DVO_OK);
  const int w = golden().width, h = golden().height;
  dvo_session_options one = dvo_session_default_options();
  one.num_threads = 1;
  const std::vector<FrameOutput> want = stream_outputs(model.m, one);  // single-threaded reference
  ASSERT_EQ(want.size(), 2u);

  std::atomic<int> failures{0}, mismatches{0}, frames_run{0};
  // Session i of a thread: 1 or 2 threads (i % 2), 1 or 2 frames (i / 2 % 2).
  auto work = [&](int sessions) {
    std::vector<std::thread> threads;
    for (int t = 0; t < kThreads; ++t) {
      threads.emplace_back([&, t] {
        FrameOutput got;
        for (int i = 0; i < sessions; ++i) {
          dvo_session_options o = dvo_session_default_options();
          o.num_threads = 1 + (i + t) % 2;
          dvo_session* s = nullptr;
          if (dvo_session_create(model.m, &o, &s) != DVO_OK) {
            failures.fetch_add(1);
            continue;
          }
          const int frames = 1 + (i / 2) % 2;
          for (int f = 0; f < frames; ++f) {
            const dvo_image img = image_of(golden().frames[std::size_t(f)], w, h);
            dvo_frame_result r;
            if (dvo_session_push_frame(s, &img, &r) != DVO_OK) {
              failures.fetch_add(1);
              break;
            }
            capture_into(r, &got);
            if (!same_bits(got, want[std::size_t(f)])) mismatches.fetch_add(1);
            frames_run.fetch_add(1);
          }
          dvo_session_destroy(s);
        }
      });
    }
    for (auto& th : threads) th.join();
  };

#if defined(__GLIBC__) && !defined(DVO_FAULTS_UNDER_SANITIZER)
  // glibc raises its mmap threshold to the size of each mmap'd block freed, and then keeps later
  // session arenas in per-thread heaps it rarely trims: VmRSS then swings by megabytes with which
  // thread got which heap. A fixed threshold maps every block of 64 KiB or more (the arenas) and
  // unmaps it on free, so VmRSS follows what is held.
  mallopt(M_MMAP_THRESHOLD, 64 * 1024);
#endif
  // Warm-up: the allocator's per-thread arenas, glibc's cache of thread stacks.
  work(8);
  frames_run.store(0);
  const int64_t blocks0 = live_heap_blocks(), bytes0 = live_heap_bytes();
  // Ten rounds, VmRSS after each: a leak makes it climb round after round. The later five rounds
  // may not pass the earlier five's highest by more than 512 KiB (measured: under 150 KiB).
  constexpr int kRounds = 10;
  long rss[kRounds];
  const auto t0 = std::chrono::steady_clock::now();
  for (int round = 0; round < kRounds; ++round) {
    work(per_thread / kRounds + (round < per_thread % kRounds ? 1 : 0));
    rss[round] = resident_kib();
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const int64_t blocks1 = live_heap_blocks(), bytes1 = live_heap_bytes();
  const long early = *std::max_element(rss, rss + kRounds / 2), late = *std::max_element(rss + kRounds / 2, rss + kRounds);

  EXPECT_EQ(failures.load(), 0) << dvo_last_error();
  EXPECT_EQ(mismatches.load(), 0) << "outputs differ from the single-threaded reference";
#ifndef DVO_FAULTS_UNDER_TSAN  // TSan's hooks miscount blocks (live_heap above): its bytes are exact
  EXPECT_EQ(blocks1, blocks0) << "live heap blocks after " << kThreads * per_thread << " sessions";
#endif
#ifdef DVO_FAULTS_UNDER_SANITIZER
  // The sanitizers count the bytes asked for: exact.
  EXPECT_EQ(bytes1, bytes0) << "live heap bytes after " << kThreads * per_thread << " sessions";
#else
  // glibc's usable sizes: the same blocks may come back a few bytes larger or smaller (the thread
  // bookkeeping it keeps for cached stacks); a growth of 4 bytes per session would still pass this.
  EXPECT_LE(std::llabs(static_cast<long long>(bytes1 - bytes0)), 4096LL)
      << "live heap bytes after " << kThreads * per_thread << " sessions: " << bytes0 << " -> " << bytes1;
#endif
#ifndef DVO_FAULTS_UNDER_SANITIZER
  // The sanitizers' quarantine and shadow memory make VmRSS grow without a leak: there the exact
  // counts above are the check. So under an emulator (scripts/ci_arm.sh sets DVO_TEST_EMULATOR):
  // VmRSS is then qemu-user's, which keeps state of every guest thread it ran (13 MB a round).
  if (std::getenv("DVO_TEST_EMULATOR") == nullptr) {
    EXPECT_LE(late - early, 512) << "VmRSS climbed from at most " << early << " KiB to " << late << " KiB";
  }
#endif
  std::string rounds;
  for (long r : rss) rounds += " " + std::to_string(r);
  std::printf("[faults] %d sessions on %d threads (%d frames) in %.2f s: live blocks %lld -> %lld, bytes %lld -> %lld; "
              "VmRSS after each round (KiB):%s (highest of rounds 6-10 %+ld against 1-5)\n",
              kThreads * per_thread, kThreads, frames_run.load(), seconds, static_cast<long long>(blocks0),
              static_cast<long long>(blocks1), static_cast<long long>(bytes0), static_cast<long long>(bytes1),
              rounds.c_str(), late - early);
}

// ---- bad numbers in the options ----------------------------------------------------------------

struct BadOption {
  const char* what;
  std::function<void(dvo_session_options*)> apply;
  dvo_status status;
  const char* field;  // the message names it
};

TEST(BadOptions, RefusedNamingTheFieldAndTheModelStillWorks) {
  ModelHandle model;
  ASSERT_EQ(dvo_model_open_file(golden_case("dvo_dpt_ad-rope").model_path.c_str(), &model.m), DVO_OK);
  const dvo_model_info info = info_of(model.m);
  const float W = static_cast<float>(info.width), H = static_cast<float>(info.height);
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  const dvo_session_options good = geometry_options(info);
  const std::vector<FrameOutput> want = stream_outputs(model.m, good);
  ASSERT_FALSE(want.empty());
  dvo_arena_info arena;
  ASSERT_EQ(dvo_session_arena_size(model.m, &good, &arena), DVO_OK);
  std::vector<uint8_t> memory(arena.arena_bytes + 2 * DVO_ALIGNMENT);  // the largest: self_check on
  uint8_t* aligned = memory.data() + (DVO_ALIGNMENT - reinterpret_cast<uintptr_t>(memory.data()) % DVO_ALIGNMENT) % DVO_ALIGNMENT;

  std::vector<BadOption> bad = {
      {"fx NaN", [&](dvo_session_options* o) { o->fx = nan; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic fx"},
      {"fy +inf", [&](dvo_session_options* o) { o->fy = inf; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic fy"},
      {"cx -inf", [&](dvo_session_options* o) { o->cx = -inf; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic cx"},
      {"cy NaN", [&](dvo_session_options* o) { o->cy = nan; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic cy"},
      {"fx zero", [&](dvo_session_options* o) { o->fx = 0; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsics"},
      {"fy zero", [&](dvo_session_options* o) { o->fy = 0; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsics"},
      {"fx negative", [&](dvo_session_options* o) { o->fx = -0.8f * W; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic fx"},
      {"fy negative", [&](dvo_session_options* o) { o->fy = -1; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic fy"},
      {"fx below W / 100 (a field of view above 179 degrees)", [&](dvo_session_options* o) { o->fx = 0.009f * W; },
       DVO_ERROR_INVALID_ARGUMENT, "intrinsic fx"},
      {"fy above 1000 H", [&](dvo_session_options* o) { o->fy = 1001 * H; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic fy"},
      {"fx 1e30", [&](dvo_session_options* o) { o->fx = 1e30f; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic fx"},
      {"fx subnormal", [&](dvo_session_options* o) { o->fx = 1e-40f; }, DVO_ERROR_INVALID_ARGUMENT, "intrinsic fx"},
      {"cx left of the image", [&](dvo_session_options* o) { o->cx = -0.6f; }, DVO_ERROR_INVALID_ARGUMENT, "principal point's cx"},
      {"cx right of the image", [&](dvo_session_options* o) { o->cx = W; }, DVO_ERROR_INVALID_ARGUMENT, "principal point's cx"},
      {"cy above the image", [&](dvo_session_options* o) { o->cy = -100; }, DVO_ERROR_INVALID_ARGUMENT, "principal point's cy"},
      {"cy below the image", [&](dvo_session_options* o) { o->cy = H - 0.4f; }, DVO_ERROR_INVALID_ARGUMENT, "principal point's cy"},
      {"cx in input pixels (2x the model)", [&](dvo_session_options* o) { o->cx = 1.5f * W; },
       DVO_ERROR_INVALID_ARGUMENT, "principal point's cx"},
      {"self_check 2", [&](dvo_session_options* o) { o->self_check = 2; }, DVO_ERROR_INVALID_ARGUMENT, "self_check"},
      {"pose_refine -1", [&](dvo_session_options* o) { o->pose_refine = -1; }, DVO_ERROR_INVALID_ARGUMENT,
       "pose_refine"},
      {"pose_symmetric 2", [&](dvo_session_options* o) { o->pose_symmetric = 2; }, DVO_ERROR_INVALID_ARGUMENT,
       "pose_symmetric"},
      {"input size negative", [&](dvo_session_options* o) { o->input_width = o->input_height = -1; },
       DVO_ERROR_INVALID_ARGUMENT, "input_width"},
      {"input height negative", [&](dvo_session_options* o) { o->input_width = 64, o->input_height = INT_MIN; },
       DVO_ERROR_INVALID_ARGUMENT, "input_height"},
      {"input size huge", [&](dvo_session_options* o) { o->input_width = o->input_height = 1 << 20; },
       DVO_ERROR_INVALID_ARGUMENT, "input_width"},
      {"input height huge", [&](dvo_session_options* o) { o->input_width = 64, o->input_height = INT_MAX; },
       DVO_ERROR_INVALID_ARGUMENT, "input_height"},
      {"input width zero only", [&](dvo_session_options* o) { o->input_height = 80; }, DVO_ERROR_INVALID_ARGUMENT,
       "input_width"},
      {"input height zero only", [&](dvo_session_options* o) { o->input_width = 112; }, DVO_ERROR_INVALID_ARGUMENT,
       "input_height"},
      {"threads 0", [&](dvo_session_options* o) { o->num_threads = 0; }, DVO_ERROR_INVALID_ARGUMENT, "num_threads"},
      {"threads -1", [&](dvo_session_options* o) { o->num_threads = -1; }, DVO_ERROR_INVALID_ARGUMENT, "num_threads"},
      {"threads 10^6", [&](dvo_session_options* o) { o->num_threads = 1000000; }, DVO_ERROR_INVALID_ARGUMENT,
       "num_threads"},
      {"threads 65", [&](dvo_session_options* o) { o->num_threads = 65; }, DVO_ERROR_INVALID_ARGUMENT, "num_threads"},
      {"threads INT_MIN", [&](dvo_session_options* o) { o->num_threads = INT_MIN; }, DVO_ERROR_INVALID_ARGUMENT,
       "num_threads"},
      {"pixel format 2", [&](dvo_session_options* o) { const int v = 2; std::memcpy(&o->pixel_format, &v, sizeof v); },
       DVO_ERROR_INVALID_ARGUMENT, "pixel_format"},
      {"pixel format -1", [&](dvo_session_options* o) { const int v = -1; std::memcpy(&o->pixel_format, &v, sizeof v); },
       DVO_ERROR_INVALID_ARGUMENT, "pixel_format"},
      {"arena 1 byte off 64", [&](dvo_session_options* o) { o->arena = aligned + 1, o->arena_size = arena.arena_bytes; },
       DVO_ERROR_INVALID_ARGUMENT, "arena"},
      {"arena 32 bytes off 64", [&](dvo_session_options* o) { o->arena = aligned + 32, o->arena_size = arena.arena_bytes; },
       DVO_ERROR_INVALID_ARGUMENT, "aligned"},
      {"arena of size 0", [&](dvo_session_options* o) { o->arena = aligned, o->arena_size = 0; },
       DVO_ERROR_BUFFER_TOO_SMALL, "arena_size"},
      {"arena one byte short", [&](dvo_session_options* o) { o->arena = aligned, o->arena_size = arena.arena_bytes - 1; },
       DVO_ERROR_BUFFER_TOO_SMALL, "arena_size"},
      {"arena_size without an arena", [&](dvo_session_options* o) { o->arena = nullptr, o->arena_size = 4096; },
       DVO_ERROR_INVALID_ARGUMENT, "arena_size"},
  };
  int refused = 0;
  for (const BadOption& b : bad) {
    // Each with self_check (as `good`) and with pose_refine alone.
    for (int variant = 0; variant < 2; ++variant) {
      SCOPED_TRACE(std::string(b.what) + (variant ? ", pose_refine alone" : ", self_check and pose_refine"));
      dvo_session_options o = good;
      if (variant) o.self_check = 0;
      ASSERT_EQ(dvo_session_arena_size(model.m, &o, &arena), DVO_OK);  // the arena cases size from it
      b.apply(&o);
      dvo_session* s = reinterpret_cast<dvo_session*>(0x1);
      const dvo_status st = dvo_session_create(model.m, &o, &s);
      const std::string message = dvo_last_error();
      EXPECT_EQ(st, b.status) << message;
      EXPECT_EQ(s, nullptr);
      EXPECT_NE(message.find(b.field), std::string::npos) << "the message names " << b.field << ": " << message;
      // dvo_session_arena_size reads the same options (and no arena size): it agrees.
      dvo_arena_info ai;
      const dvo_status sized = dvo_session_arena_size(model.m, &o, &ai);
      EXPECT_EQ(sized, b.status == DVO_ERROR_BUFFER_TOO_SMALL ? DVO_OK : b.status) << dvo_last_error();
      refused += st == b.status;
    }
  }

  // The edges of the rules are accepted: a focal length of exactly W / 100 and 1000 H, the
  // principal point on the image's border; the intrinsics are not read with both flags off.
  const std::vector<std::pair<const char*, std::function<void(dvo_session_options*)>>> edges = {
      {"fx = W / 100", [&](dvo_session_options* o) { o->fx = W / 100; }},
      {"fy = 1000 H", [&](dvo_session_options* o) { o->fy = 1000 * H; }},
      {"cx = -0.5, cy = H - 0.5", [&](dvo_session_options* o) { o->cx = -0.5f, o->cy = H - 0.5f; }},
      {"cx = W - 0.5, cy = -0.5", [&](dvo_session_options* o) { o->cx = W - 0.5f, o->cy = -0.5f; }},
      {"NaN intrinsics with both flags off",
       [&](dvo_session_options* o) { o->self_check = o->pose_refine = 0, o->fx = o->fy = o->cx = o->cy = nan; }},
      {"64 threads", [&](dvo_session_options* o) { o->num_threads = 64; }},
      {"the caller's arena, exact", [&](dvo_session_options* o) { o->arena = aligned, o->arena_size = arena.arena_bytes; }},
  };
  ASSERT_EQ(dvo_session_arena_size(model.m, &good, &arena), DVO_OK);
  for (const auto& e : edges) {
    dvo_session_options o = good;
    e.second(&o);
    SessionHandle s;
    EXPECT_EQ(dvo_session_create(model.m, &o, &s.s), DVO_OK) << e.first << ": " << dvo_last_error();
  }

  // Bad model options and null pointers.
  const std::string path = golden_case("dvo_dpt_ad-rope").model_path;
  const AlignedBytes bytes = read_file_aligned(path);
  for (int k : {-1, DVO_KERNELS_ARM_I8MM + 1, 42, INT_MAX}) {  // below, one past the last family, far
    dvo_model_options mo = dvo_model_default_options();
    std::memcpy(&mo.kernels, &k, sizeof k);
    dvo_model* m = reinterpret_cast<dvo_model*>(0x1);
    EXPECT_EQ(dvo_model_open_file_ex(path.c_str(), &mo, &m), DVO_ERROR_INVALID_ARGUMENT) << k;
    EXPECT_NE(std::strstr(dvo_last_error(), "kernels"), nullptr) << dvo_last_error();
    EXPECT_EQ(m, nullptr);
    EXPECT_EQ(dvo_model_open_memory_ex(bytes.get(), bytes.size, &mo, &m), DVO_ERROR_INVALID_ARGUMENT) << k;
    EXPECT_NE(std::strstr(dvo_last_error(), "kernels"), nullptr) << dvo_last_error();
  }
  struct NullCase {
    const char* what;
    std::function<dvo_status()> call;
    const char* field;
  };
  dvo_model* m = nullptr;
  dvo_session* s = nullptr;
  dvo_arena_info ai;
  dvo_frame_result r;
  dvo_session_stats st;
  const dvo_image img = image_of(golden().frames[0], golden().width, golden().height);
  SessionHandle live;
  ASSERT_EQ(dvo_session_create(model.m, &good, &live.s), DVO_OK);
  const std::vector<NullCase> nulls = {
      {"open_file path", [&] { return dvo_model_open_file(nullptr, &m); }, "path"},
      {"open_file out", [&] { return dvo_model_open_file(path.c_str(), nullptr); }, "out_model"},
      {"open_memory data", [&] { return dvo_model_open_memory(nullptr, bytes.size, &m); }, "buffer"},
      {"open_memory misaligned", [&] { return dvo_model_open_memory(bytes.get() + 8, bytes.size - 8, &m); }, "aligned"},
      {"open_memory out", [&] { return dvo_model_open_memory(bytes.get(), bytes.size, nullptr); }, "out_model"},
      {"create model", [&] { return dvo_session_create(nullptr, &good, &s); }, "model"},
      {"create out", [&] { return dvo_session_create(model.m, &good, nullptr); }, "out_session"},
      {"arena_size model", [&] { return dvo_session_arena_size(nullptr, &good, &ai); }, "model"},
      {"arena_size out", [&] { return dvo_session_arena_size(model.m, &good, nullptr); }, "out_info"},
      {"get_info out", [&] { return dvo_model_get_info(model.m, nullptr); }, "out_info"},
      {"push_frame session", [&] { return dvo_session_push_frame(nullptr, &img, &r); }, "session"},
      {"push_frame image", [&] { return dvo_session_push_frame(live.s, nullptr, &r); }, "image"},
      {"push_frame result", [&] { return dvo_session_push_frame(live.s, &img, nullptr); }, "out_result"},
      {"push_frame pixels", [&] {
         const dvo_image none{nullptr, img.width, img.height, img.stride_bytes};
         return dvo_session_push_frame(live.s, &none, &r);
       }, "data"},
      {"get_stats out", [&] { return dvo_session_get_stats(live.s, nullptr); }, "out_stats"},
      {"reset session", [&] { return dvo_session_reset(nullptr); }, "session"},
  };
  for (const NullCase& n : nulls) {
    EXPECT_EQ(n.call(), DVO_ERROR_INVALID_ARGUMENT) << n.what;
    EXPECT_NE(std::strstr(dvo_last_error(), n.field), nullptr) << n.what << ": " << dvo_last_error();
  }
  EXPECT_EQ(m, nullptr);
  EXPECT_EQ(s, nullptr);
  ASSERT_EQ(dvo_session_get_stats(live.s, &st), DVO_OK);
  EXPECT_EQ(st.frames, 0u) << "refused frames leave the session as it was";

  // The model is still usable, with the outputs it gave before.
  EXPECT_TRUE(same_outputs(stream_outputs(model.m, good), want));
  std::printf("[faults] bad options: %d of %zu refusals with the status and the field named; %zu edge cases accepted\n",
              refused, 2 * bad.size(), edges.size());
}

}  // namespace
}  // namespace dvo_test
