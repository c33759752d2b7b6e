// Helpers of the reliability tests (test_reliability.cc, test_soak.cc): captured outputs,
// synthetic hostile images, file surgery on golden models.
#pragma once

#include <fcntl.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "dvo/dvo.h"
#include "test_util.h"

namespace dvo_test {

// One frame's outputs, copied out of the session's arena.
struct FrameOutput {
  std::vector<float> depth;
  float pose6[6];
  float pose[16];
  int first = 0;
  uint64_t index = 0;
};

// Into `o`, reusing its depth buffer: no allocation once it has the size (the soak's loop must
// allocate nothing, or ASan's quarantine of the freed copies grows the resident set).
inline void capture_into(const dvo_frame_result& r, FrameOutput* o) {
  o->depth.resize(std::size_t(r.depth_width) * r.depth_height);
  for (int y = 0; y < r.depth_height; ++y)
    std::memcpy(o->depth.data() + std::size_t(y) * r.depth_width, r.depth + std::size_t(y) * r.depth_stride,
                sizeof(float) * std::size_t(r.depth_width));
  std::memcpy(o->pose6, r.pose6, sizeof(o->pose6));
  std::memcpy(o->pose, r.pose, sizeof(o->pose));
  o->first = r.is_first_frame;
  o->index = r.frame_index;
}

inline FrameOutput capture_output(const dvo_frame_result& r) {
  FrameOutput o;
  capture_into(r, &o);
  return o;
}

// Bit-identical (memcmp, so NaN == NaN of the same bits and -0 != +0).
inline bool same_bits(const FrameOutput& a, const FrameOutput& b) {
  return a.depth.size() == b.depth.size() &&
         std::memcmp(a.depth.data(), b.depth.data(), a.depth.size() * sizeof(float)) == 0 &&
         std::memcmp(a.pose6, b.pose6, sizeof(a.pose6)) == 0 && std::memcmp(a.pose, b.pose, sizeof(a.pose)) == 0 &&
         a.first == b.first;
}

// Synthetic 8-bit RGB images, rows packed.
enum class Pattern { kZero, kFull, kNoise, kChecker };
inline const char* pattern_name(Pattern p) {
  switch (p) {
    case Pattern::kZero: return "all-zero";
    case Pattern::kFull: return "all-255";
    case Pattern::kNoise: return "noise";
    case Pattern::kChecker: return "checkerboard";
  }
  return "?";
}
inline std::vector<uint8_t> make_image(Pattern p, int w, int h, uint32_t seed = 1) {
  std::vector<uint8_t> img(std::size_t(w) * h * 3, 0);
  std::mt19937 rng(seed);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int c = 0; c < 3; ++c) {
        uint8_t v = 0;
        switch (p) {
          case Pattern::kZero: v = 0; break;
          case Pattern::kFull: v = 255; break;
          case Pattern::kNoise: v = static_cast<uint8_t>(rng()); break;
          case Pattern::kChecker: v = ((x / 8 + y / 8) % 2) ? 255 : 0; break;
        }
        img[(std::size_t(y) * w + x) * 3 + c] = v;
      }
  return img;
}

// The golden case of that name (aborts the test when missing).
inline const GoldenCase& golden_case(const std::string& name) {
  for (const GoldenCase& c : golden().cases)
    if (c.name == name) return c;
  ADD_FAILURE() << "no golden case " << name;
  return golden().cases[0];
}

// VmRSS of this process in KiB (0 when /proc is unavailable). Read with open/read into a stack
// buffer, not stdio: fopen allocates, and the soak samples this inside its allocation-free loop.
inline long resident_kib() {
  const int fd = ::open("/proc/self/status", O_RDONLY | O_CLOEXEC);
  if (fd < 0) return 0;
  char buf[8192];
  std::size_t used = 0;
  for (ssize_t n; used < sizeof(buf) - 1 && (n = ::read(fd, buf + used, sizeof(buf) - 1 - used)) > 0;)
    used += std::size_t(n);
  ::close(fd);
  buf[used] = '\0';
  const char* line = std::strstr(buf, "\nVmRSS:");
  return line ? std::strtol(line + 7, nullptr, 10) : 0;
}

}  // namespace dvo_test
