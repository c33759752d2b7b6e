#include "model_file.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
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

// Stored float weights must be finite and within +-65504 (the fp16 range). The file has no
// checksum over its data, and one flipped bit in a weight's exponent turns 1.5f into NaN or 0.02f
// into 7e36, enough to overflow every activation downstream. Trained ViT weights are O(1) (the
// golden and bundled models stay below 2), so any value outside the fp16 range is taken as
// corruption: this catches a NaN/Inf and a flip of the top exponent bits of any weight above
// 2^-48. The scan costs one pass over the weights at open (memory bandwidth).
constexpr float kMaxWeightMagnitude = 65504.0f;

// The file's floats are little-endian, as are the hosts the runtime builds for (x86-64, aarch64):
// a weight's bits are read with a plain load.
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "model files are little-endian");

// The largest magnitude (bits & magnitude_mask) of block[0, kBlock): a fixed-length max
// reduction, which the compiler vectorises at -O2, so the scan runs at memory speed.
constexpr std::size_t kScanBlock = 256;

template <typename Bits>
Bits block_max_magnitude(const uint8_t* block, Bits magnitude_mask) {
  Bits m = 0;
  for (std::size_t i = 0; i < kScanBlock; ++i) {
    Bits v;
    std::memcpy(&v, block + i * sizeof(Bits), sizeof(Bits));
    m = std::max(m, Bits(v & magnitude_mask));
  }
  return m;
}

template <typename Bits>
int64_t first_bad(const uint8_t* data, uint64_t count, Bits magnitude_mask, Bits limit) {
  auto bad = [&](uint64_t i) {
    Bits v;
    std::memcpy(&v, data + i * sizeof(Bits), sizeof(Bits));
    return Bits(v & magnitude_mask) > limit;
  };
  uint64_t start = 0;
  for (; start + kScanBlock <= count; start += kScanBlock) {
    if (block_max_magnitude<Bits>(data + start * sizeof(Bits), magnitude_mask) <= limit) continue;
    for (uint64_t i = start;; ++i)
      if (bad(i)) return int64_t(i);
  }
  for (uint64_t i = start; i < count; ++i)
    if (bad(i)) return int64_t(i);
  return -1;
}

// Index of the first value of `count` IEEE floats of `bytes` each (4: fp32, 2: fp16) that is NaN,
// infinite or beyond kMaxWeightMagnitude, or -1. |v| as bits: NaN and Inf have the largest
// exponent, so one compare of the magnitude bits covers all three.
int64_t first_bad_weight(const uint8_t* data, uint64_t count, std::size_t bytes) {
  if (bytes == 4) {
    uint32_t limit;
    std::memcpy(&limit, &kMaxWeightMagnitude, 4);
    return first_bad<uint32_t>(data, count, 0x7FFFFFFFu, limit);
  }
  return first_bad<uint16_t>(data, count, 0x7FFFu, 0x7BFFu);  // 0x7C00 and above: fp16 Inf / NaN
}

bool is_float(fb::DType t) { return t == fb::DType::F32 || t == fb::DType::F16; }

// Affine quantisation parameters (schema: real = scale * (q - zero_point), one pair for the
// tensor when axis = -1, else one per index along `axis`): only on integer tensors, tables as
// long as the axis, scales finite and > 0, zero points representable in the dtype, the static
// input scale finite and >= 0. (The weight binder then checks what its kernels support.)
dvo_status check_quantization(const fb::Tensor* t, const std::vector<int64_t>& shape) {
  const fb::Quantization* q = t->quant();
  const char* name = t->name()->c_str();
  if (is_float(t->dtype()))
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' is floating point but carries quantisation parameters", name);
  const auto* scale = q->scale();
  const auto* zero = q->zero_point();
  const int axis = q->axis();
  if (axis < -1 || axis >= static_cast<int>(shape.size()))
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': quantisation axis %d is outside [-1, %zu)", name, axis,
                shape.size());
  const uint64_t expected = axis < 0 ? 1 : static_cast<uint64_t>(shape[static_cast<std::size_t>(axis)]);
  if (!scale || scale->size() != expected)
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': %u quantisation scales for axis %d, expected %llu", name,
                scale ? scale->size() : 0u, axis, static_cast<unsigned long long>(expected));
  if (zero && zero->size() != expected)
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': %u zero points for axis %d, expected %llu", name,
                zero->size(), axis, static_cast<unsigned long long>(expected));
  for (flatbuffers::uoffset_t i = 0; i < scale->size(); ++i) {
    const float v = scale->Get(i);
    if (!std::isfinite(v) || v <= 0)
      return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': quantisation scale[%u] = %g must be finite and > 0", name,
                  i, v);
  }
  // Static activation scale (format 1.1): 0 = dynamic, else a positive finite scale.
  if (!std::isfinite(q->input_scale()) || q->input_scale() < 0)
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': quantisation input_scale %g must be finite and >= 0", name,
                q->input_scale());
  int64_t lo = INT32_MIN, hi = INT32_MAX;
  if (t->dtype() == fb::DType::I8) lo = -128, hi = 127;
  if (t->dtype() == fb::DType::U8) lo = 0, hi = 255;
  for (flatbuffers::uoffset_t i = 0; zero && i < zero->size(); ++i) {
    const int64_t z = zero->Get(i);
    if (z < lo || z > hi)
      return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': zero_point[%u] = %lld is outside [%lld, %lld]", name, i,
                  static_cast<long long>(z), static_cast<long long>(lo), static_cast<long long>(hi));
  }
  return DVO_OK;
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

void ModelFile::release_pages(const void* data, std::size_t bytes) const {
  if (!mapping_ || bytes == 0) return;
  static const uintptr_t page = static_cast<uintptr_t>(sysconf(_SC_PAGESIZE));
  const uintptr_t begin = (reinterpret_cast<uintptr_t>(data) + page - 1) / page * page;
  const uintptr_t end = (reinterpret_cast<uintptr_t>(data) + bytes) / page * page;
  // Advice only: a failure leaves the pages resident, which is where they were.
  if (end > begin) madvise(reinterpret_cast<void*>(begin), end - begin, MADV_DONTNEED);
}

const TensorRecord* ModelFile::find(std::string_view name) const {
  const auto it = by_name_.find(name);
  return it == by_name_.end() ? nullptr : &tensors_[it->second];
}

// Opening runs three phases, each on bytes the previous one vouched for: the preamble (magic,
// version, checksum, section bounds), the flatbuffers verifier over the metadata, then every
// tensor record against the data section.
dvo_status ModelFile::parse() {
  DVO_RETURN_IF_ERROR(parse_preamble());
  DVO_RETURN_IF_ERROR(verify_metadata());
  return index_tensors();
}

dvo_status ModelFile::parse_preamble() {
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
  // No flag is defined in format 1.0; a later minor may define optional ones, which this
  // runtime cannot tell from required ones, so any set flag is refused.
  const uint32_t flags = read_le<uint32_t>(p + 56);
  if (flags != 0)
    return fail(h.version_minor > DVO_FORMAT_VERSION_MINOR ? DVO_ERROR_UNSUPPORTED : DVO_ERROR_INVALID_MODEL,
                "preamble flags 0x%x are not defined in format %u.%u", flags, h.version_major, h.version_minor);
  h.flatbuffer_offset = read_le<uint64_t>(p + 16);
  h.flatbuffer_size = read_le<uint64_t>(p + 24);
  h.data_offset = read_le<uint64_t>(p + 32);
  h.data_size = read_le<uint64_t>(p + 40);
  h.file_size = read_le<uint64_t>(p + 48);
  return check_sections();
}

dvo_status ModelFile::check_sections() const {
  const Preamble& h = preamble_;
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
  if (h.data_offset + h.data_size != h.file_size)
    return fail(DVO_ERROR_INVALID_MODEL, "data section [%llu, +%llu) does not end at the end of the file (%llu)",
                static_cast<unsigned long long>(h.data_offset), static_cast<unsigned long long>(h.data_size),
                static_cast<unsigned long long>(h.file_size));
  return DVO_OK;
}

dvo_status ModelFile::verify_metadata() {
  const uint8_t* fbuf = bytes_ + preamble_.flatbuffer_offset;
  flatbuffers::Verifier verifier(fbuf, preamble_.flatbuffer_size, /*max_depth=*/64, /*max_tables=*/1u << 20);
  if (!fb::VerifyModelBuffer(verifier))
    return fail(DVO_ERROR_INVALID_MODEL, "metadata failed flatbuffers verification (corrupt or not a DVOM buffer)");
  root_ = fb::GetModel(fbuf);
  return DVO_OK;
}

dvo_status ModelFile::index_tensors() {
  // The index (records, shapes, the name map) is standard containers: a failed allocation throws
  // and is returned as OUT_OF_MEMORY; what was indexed is freed with the file.
  return catch_alloc_failure("the tensor index (records, shapes, names)", [&] {
    const auto* list = root_->tensors();
    tensors_.clear();
    tensors_.reserve(list->size());
    by_name_.clear();
    for (flatbuffers::uoffset_t i = 0; i < list->size(); ++i) {
      const fb::Tensor* t = list->Get(i);
      TensorRecord r;
      DVO_RETURN_IF_ERROR(read_tensor(t, &r));
      if (!by_name_.emplace(r.name, tensors_.size()).second)
        return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' appears twice", t->name()->c_str());
      tensors_.push_back(std::move(r));
    }
    return DVO_OK;
  });
}

// One tensor record: its shape, dtype and data bounds, its quantisation parameters, and (for float
// data) the values themselves.
dvo_status ModelFile::read_tensor(const fb::Tensor* t, TensorRecord* out) const {
  TensorRecord& r = *out;
  const char* name = t->name()->c_str();
  r.name = std::string_view(name, t->name()->size());
  // The flatbuffers verifier checks a vector's length field for 4-byte alignment, not its
  // elements for theirs: a hostile offset can put the int64 shape at 4 mod 8, and reading it
  // would be a misaligned load (undefined behaviour; found by fuzz_model_open). A flatbuffers
  // builder always aligns it, so a misaligned one is corruption.
  if (reinterpret_cast<uintptr_t>(t->shape()->Data()) % alignof(int64_t) != 0)
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': its shape vector is misaligned in the metadata", name);
  if (t->shape()->size() > kMaxRank)
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' has rank %u (max %d)", name, t->shape()->size(), kMaxRank);
  uint64_t elements = 1;
  for (int64_t d : *t->shape()) {
    if (d <= 0 || d > (int64_t(1) << 32) || elements > (uint64_t(1) << 40) / uint64_t(d))
      return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' has an invalid dimension %lld", name,
                  static_cast<long long>(d));
    elements *= uint64_t(d);
    r.shape.push_back(d);
  }
  const std::size_t esize = dtype_bytes(t->dtype());
  if (esize == 0)
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' has unknown dtype %d", name, static_cast<int>(t->dtype()));
  r.dtype = static_cast<int>(t->dtype());
  // A pre-packed Linear weight (format 1.1) is laid out for one kernel family, padded to its
  // blocks: here it only has to be at least as long as its elements; the weight binder checks
  // that it is a Linear weight and the exact packed length of the family that reads it in place.
  const bool packed = t->packing() != fb::Packing::Reference;
  if (packed ? t->data_size() < elements * esize || t->data_size() % esize != 0 : t->data_size() != elements * esize)
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': %llu data bytes for %llu elements of %zu bytes", name,
                static_cast<unsigned long long>(t->data_size()), static_cast<unsigned long long>(elements), esize);
  if (t->data_offset() % DVO_ALIGNMENT != 0 || !fits(t->data_offset(), t->data_size(), preamble_.data_size))
    return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s': data [%llu, +%llu) is misaligned or past the data section",
                name, static_cast<unsigned long long>(t->data_offset()),
                static_cast<unsigned long long>(t->data_size()));
  r.data = bytes_ + preamble_.data_offset + t->data_offset();
  r.bytes = static_cast<std::size_t>(t->data_size());
  if (t->quant()) DVO_RETURN_IF_ERROR(check_quantization(t, r.shape));
  if (is_float(t->dtype())) {
    // Packed float data holds values only (weights and zero padding): scan all of them. The pages
    // stay: a tensor used in place is read by every frame, and the binder releases those of a
    // layer it repacks once the packed copy exists.
    const int64_t bad = first_bad_weight(r.data, packed ? t->data_size() / esize : elements, esize);
    if (bad >= 0) {
      if (esize == 2)
        return fail(DVO_ERROR_INVALID_MODEL, "tensor '%s' holds a NaN or infinity at element %lld: the file is corrupt",
                    name, static_cast<long long>(bad));
      float v;
      std::memcpy(&v, r.data + 4 * bad, 4);
      return fail(DVO_ERROR_INVALID_MODEL,
                  "tensor '%s' holds %g at element %lld, not a finite weight within +-65504: the file is corrupt", name,
                  static_cast<double>(v), static_cast<long long>(bad));
    }
  }
  return DVO_OK;
}

}  // namespace dvo
