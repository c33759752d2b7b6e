#include "model_file.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "dvo_model_generated.h"
#include "errors.h"

namespace dvo {
namespace {

constexpr char kMagic[8] = {'C', 'R', 'O', 'C', 'O', 'D', 'V', 'O'};
constexpr std::size_t kPreambleBytes = 64;
constexpr int kMaxRank = 8;

template <typename T>
T read_le(const uint8_t* p) {
  T v = 0;
  for (std::size_t i = 0; i < sizeof(T); ++i) v |= static_cast<T>(p[i]) << (8 * i);
  return v;
}

// zlib's CRC-32 (reflected, polynomial 0xEDB88320), bitwise: only the 60 preamble bytes use it.
uint32_t crc32(const uint8_t* p, std::size_t n) {
  uint32_t crc = 0xFFFFFFFFu;
  for (std::size_t i = 0; i < n; ++i) {
    crc ^= p[i];
    for (int b = 0; b < 8; ++b) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return ~crc;
}

std::size_t dtype_bytes(fb::DType t) {
  switch (t) {
    case fb::DType::F32: return 4;
    case fb::DType::F16: return 2;
    case fb::DType::I8: return 1;
    case fb::DType::U8: return 1;
    case fb::DType::I32: return 4;
  }
  return 0;
}

// a + b without wrapping past `limit`.
bool fits(uint64_t offset, uint64_t size, uint64_t limit) {
  return offset <= limit && size <= limit - offset;
}

}  // namespace

int64_t TensorRecord::elements() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

ModelFile::~ModelFile() {
  if (mapping_) munmap(mapping_, mapping_size_);
}

dvo_status ModelFile::open_file(const char* path) {
  if (!path) return fail(DVO_ERROR_INVALID_ARGUMENT, "model path is null");
  const int fd = ::open(path, O_RDONLY | O_CLOEXEC);
  if (fd < 0) return fail(DVO_ERROR_IO, "cannot open '%s': %s", path, std::strerror(errno));
  struct stat st;
  if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    return fail(DVO_ERROR_IO, "'%s' is not a regular file", path);
  }
  const std::size_t size = static_cast<std::size_t>(st.st_size);
  if (size < kPreambleBytes) {
    ::close(fd);
    return fail(DVO_ERROR_INVALID_MODEL, "'%s' is %zu bytes, too short for a .dvo file", path, size);
  }
  void* map = mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
  ::close(fd);
  if (map == MAP_FAILED) return fail(DVO_ERROR_IO, "cannot map '%s': %s", path, std::strerror(errno));
  mapping_ = map;
  mapping_size_ = size;
  bytes_ = static_cast<const uint8_t*>(map);
  size_ = size;
  const dvo_status s = parse();
  return s == DVO_OK ? s : add_context(s, path);
}

dvo_status ModelFile::open_memory(const void* data, std::size_t size) {
  if (!data) return fail(DVO_ERROR_INVALID_ARGUMENT, "model buffer is null");
  if (reinterpret_cast<uintptr_t>(data) % DVO_ALIGNMENT != 0)
    return fail(DVO_ERROR_INVALID_ARGUMENT,
                "model buffer must be %d-byte aligned (address %% %d = %u)", DVO_ALIGNMENT,
                DVO_ALIGNMENT, static_cast<unsigned>(reinterpret_cast<uintptr_t>(data) % DVO_ALIGNMENT));
  bytes_ = static_cast<const uint8_t*>(data);
  size_ = size;
  return parse();
}

const TensorRecord* ModelFile::find(std::string_view name) const {
  const auto it = by_name_.find(name);
  return it == by_name_.end() ? nullptr : &tensors_[it->second];
}

dvo_status ModelFile::parse() {
  if (size_ < kPreambleBytes)
    return fail(DVO_ERROR_INVALID_MODEL, "%zu bytes is too short for a .dvo file (preamble is 64)", size_);
  const uint8_t* p = bytes_;
  if (std::memcmp(p, kMagic, sizeof(kMagic)) != 0)
    return fail(DVO_ERROR_INVALID_MODEL, "not a .dvo file (magic is not \"CROCODVO\")");
  Preamble& h = preamble_;
  h.version_major = read_le<uint16_t>(p + 8);
  h.version_minor = read_le<uint16_t>(p + 10);
  // The version is checked before the checksum: a newer major may lay out the preamble
  // differently, and the user needs to hear "update the runtime", not "corrupt file".
  if (h.version_major > DVO_FORMAT_VERSION_MAJOR)
    return fail(DVO_ERROR_UNSUPPORTED,
                "model format version %u.%u is newer than this runtime supports (%d.x): "
                "update the runtime or convert the model with a matching dvo_convert",
                h.version_major, h.version_minor, DVO_FORMAT_VERSION_MAJOR);
  if (h.version_major < 1)
    return fail(DVO_ERROR_INVALID_MODEL, "model format version %u.%u is invalid", h.version_major,
                h.version_minor);
  const uint32_t stored_crc = read_le<uint32_t>(p + 60);
  if (crc32(p, 60) != stored_crc)
    return fail(DVO_ERROR_INVALID_MODEL, "preamble checksum mismatch: the file is corrupt");
  if (read_le<uint32_t>(p + 12) != kPreambleBytes)
    return fail(DVO_ERROR_INVALID_MODEL, "preamble size %u, expected 64", read_le<uint32_t>(p + 12));
  h.flatbuffer_offset = read_le<uint64_t>(p + 16);
  h.flatbuffer_size = read_le<uint64_t>(p + 24);
  h.data_offset = read_le<uint64_t>(p + 32);
  h.data_size = read_le<uint64_t>(p + 40);
  h.file_size = read_le<uint64_t>(p + 48);
  if (h.file_size != size_)
    return fail(DVO_ERROR_INVALID_MODEL, "file is %zu bytes but its preamble says %llu: truncated or padded",
                size_, static_cast<unsigned long long>(h.file_size));
  if (h.flatbuffer_offset < kPreambleBytes || h.flatbuffer_offset % 8 != 0 ||
      !fits(h.flatbuffer_offset, h.flatbuffer_size, size_))
    return fail(DVO_ERROR_INVALID_MODEL, "metadata section [%llu, +%llu) lies outside the file",
                static_cast<unsigned long long>(h.flatbuffer_offset),
                static_cast<unsigned long long>(h.flatbuffer_size));
  if (h.data_offset % DVO_ALIGNMENT != 0 || h.data_offset < h.flatbuffer_offset + h.flatbuffer_size ||
      !fits(h.data_offset, h.data_size, size_))
    return fail(DVO_ERROR_INVALID_MODEL, "data section [%llu, +%llu) is misaligned or outside the file",
                static_cast<unsigned long long>(h.data_offset),
                static_cast<unsigned long long>(h.data_size));

  const uint8_t* fbuf = p + h.flatbuffer_offset;
  flatbuffers::Verifier verifier(fbuf, h.flatbuffer_size, /*max_depth=*/64, /*max_tables=*/1u << 20);
  if (!fb::VerifyModelBuffer(verifier))
    return fail(DVO_ERROR_INVALID_MODEL, "metadata failed flatbuffers verification (corrupt or not a DVOM buffer)");
  root_ = fb::GetModel(fbuf);

  const uint8_t* data = p + h.data_offset;
  const auto* list = root_->tensors();
  tensors_.clear();
  tensors_.reserve(list->size());
  by_name_.clear();
  for (flatbuffers::uoffset_t i = 0; i < list->size(); ++i) {
    const fb::Tensor* t = list->Get(i);
    TensorRecord r;
    r.name = std::string_view(t->name()->c_str(), t->name()->size());
    if (t->shape()->size() > kMaxRank)
      return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' has rank %u (max %d)", t->name()->c_str(),
                  t->shape()->size(), kMaxRank);
    uint64_t elements = 1;
    for (int64_t d : *t->shape()) {
      if (d <= 0 || d > (int64_t(1) << 32) || elements > (uint64_t(1) << 40) / uint64_t(d))
        return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' has an invalid dimension %lld",
                    t->name()->c_str(), static_cast<long long>(d));
      elements *= uint64_t(d);
      r.shape.push_back(d);
    }
    const std::size_t esize = dtype_bytes(t->dtype());
    if (esize == 0)
      return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' has unknown dtype %d", t->name()->c_str(),
                  static_cast<int>(t->dtype()));
    r.dtype = static_cast<int>(t->dtype());
    if (t->data_size() != elements * esize)
      return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': %llu data bytes for %llu elements of %zu bytes",
                  t->name()->c_str(), static_cast<unsigned long long>(t->data_size()),
                  static_cast<unsigned long long>(elements), esize);
    if (t->data_offset() % DVO_ALIGNMENT != 0 || !fits(t->data_offset(), t->data_size(), h.data_size))
      return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': data [%llu, +%llu) is misaligned or past the data section",
                  t->name()->c_str(), static_cast<unsigned long long>(t->data_offset()),
                  static_cast<unsigned long long>(t->data_size()));
    r.data = data + t->data_offset();
    r.bytes = static_cast<std::size_t>(t->data_size());
    if (!by_name_.emplace(r.name, tensors_.size()).second)
      return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' appears twice", t->name()->c_str());
    tensors_.push_back(std::move(r));
  }
  return DVO_OK;
}

}  // namespace dvo
