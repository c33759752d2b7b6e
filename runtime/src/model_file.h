// The .dvo container: a 64-byte preamble, the flatbuffer metadata, the 64-byte aligned tensor
// data (docs/MODEL_FORMAT.md). Opening maps or borrows the bytes, checks the preamble, runs the
// flatbuffers verifier, then bounds-checks every tensor record; nothing is read before it is
// verified, and weights are then used in place.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include "dvo/dvo.h"

namespace dvo {
namespace fb {
struct Model;
struct Tensor;
}

struct TensorRecord {
  std::string_view name;
  std::vector<int64_t> shape;
  int dtype = 0;  // dvo::fb::DType
  const uint8_t* data = nullptr;
  std::size_t bytes = 0;
  int64_t elements() const;
};

struct Preamble {
  uint16_t version_major = 0;
  uint16_t version_minor = 0;
  uint64_t flatbuffer_offset = 0, flatbuffer_size = 0;
  uint64_t data_offset = 0, data_size = 0;
  uint64_t file_size = 0;
};

class ModelFile {
 public:
  ModelFile() = default;
  ~ModelFile();
  ModelFile(const ModelFile&) = delete;
  ModelFile& operator=(const ModelFile&) = delete;

  dvo_status open_file(const char* path);
  dvo_status open_memory(const void* data, std::size_t size);

  const Preamble& preamble() const { return preamble_; }
  const fb::Model* root() const { return root_; }
  const std::vector<TensorRecord>& tensors() const { return tensors_; }
  // Null when absent.
  const TensorRecord* find(std::string_view name) const;
  std::size_t weight_bytes() const { return preamble_.data_size; }
  // Drops this process's resident pages of [data, data + bytes) when they come from the mapped
  // file (madvise MADV_DONTNEED on the pages wholly inside the range): bytes read once, to verify
  // or to repack, need not stay resident. A later read faults them back from the page cache with
  // the same contents. Nothing for a model in the caller's memory, whose pages are not ours.
  void release_pages(const void* data, std::size_t bytes) const;
  // True when the model is the mapped file (open_file), false for the caller's memory.
  bool mapped() const { return mapping_ != nullptr; }

 private:
  dvo_status parse();
  dvo_status parse_preamble();
  dvo_status check_sections() const;
  dvo_status verify_metadata();
  dvo_status index_tensors();
  dvo_status read_tensor(const fb::Tensor* t, TensorRecord* out) const;

  const uint8_t* bytes_ = nullptr;
  std::size_t size_ = 0;
  void* mapping_ = nullptr;  // set when we own an mmap
  std::size_t mapping_size_ = 0;
  Preamble preamble_;
  const fb::Model* root_ = nullptr;
  std::vector<TensorRecord> tensors_;
  std::unordered_map<std::string_view, std::size_t> by_name_;
};

}  // namespace dvo
