// Helpers shared by the runtime tests: the golden set written by tests/golden/make_golden.py,
// aligned file buffers, error measures, and a re-writer that builds altered .dvo files.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "dvo/dvo.h"

namespace dvo_test {

struct GoldenCase {
  std::string name, variant, pos_embed;
  std::string model_path, expected_path;
  int depth_floats = 0;
};

struct GoldenSet {
  int width = 0, height = 0;
  std::vector<std::vector<uint8_t>> frames;  // RGB8, packed rows
  std::vector<GoldenCase> cases;
};

// Loaded once; aborts the test binary with a message when the golden set is missing.
const GoldenSet& golden();

// Per frame of a case: depth, pose6, pose (4x4).
struct FrameExpect {
  std::vector<float> depth;
  float pose6[6];
  float pose[16];
};
std::vector<FrameExpect> load_expected(const GoldenCase& c, int frames);

// A 64-byte aligned copy of a file (for dvo_model_open_memory and byte surgery).
struct AlignedBytes {
  std::unique_ptr<uint8_t, void (*)(void*)> data{nullptr, nullptr};
  std::size_t size = 0;
  uint8_t* get() const { return data.get(); }
};
AlignedBytes aligned_copy(const void* src, std::size_t size);
AlignedBytes read_file_aligned(const std::string& path);
std::vector<uint8_t> read_file(const std::string& path);

// ||a - b|| / ||b|| (b's norm floored at 1e-30).
double rel_l2(const float* a, const float* b, std::size_t n);

// Rebuilds a .dvo file from `src` after `edit` changes its metadata (the flatbuffers object API)
// and, optionally, the version in the preamble. Data bytes are copied unchanged.
std::vector<uint8_t> rewrite_model(const std::vector<uint8_t>& src, const std::function<void(void* model_t)>& edit,
                                   int major = DVO_FORMAT_VERSION_MAJOR, int minor = DVO_FORMAT_VERSION_MINOR);

// Recomputes the preamble checksum after a test changed preamble bytes.
void fix_preamble_crc(uint8_t* file);

// RAII wrappers.
struct ModelHandle {
  dvo_model* m = nullptr;
  ~ModelHandle() { dvo_model_close(m); }
};
struct SessionHandle {
  dvo_session* s = nullptr;
  ~SessionHandle() { dvo_session_destroy(s); }
};

dvo_image image_of(const std::vector<uint8_t>& rgb, int width, int height);

}  // namespace dvo_test
