// libFuzzer harness: dvo_model_open_memory on arbitrary bytes (docs/RELIABILITY.md).
//
// Each input is opened three ways, so mutations reach past the preamble's checksum and size
// checks: as it is; with the preamble checksum recomputed; with file_size and data_size set to
// the input's length and the checksum recomputed. A model that opens is then used: info, the
// arena plan, and (when small) a session on 1 thread that runs two frames.
// Oracle: the sanitizers (ASan, UBSan), a status other than OK/INVALID_MODEL/UNSUPPORTED/
// OUT_OF_MEMORY (opening memory does no I/O), an empty error message, or a handle that disagrees
// with the status.
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include "dvo/dvo.h"

namespace {

[[noreturn]] void oracle_failure(const char* what) {
  std::fprintf(stderr, "fuzz_model_open: %s (last error: %s)\n", what, dvo_last_error());
  std::abort();
}

uint32_t crc32(const uint8_t* p, std::size_t n) {
  uint32_t crc = 0xFFFFFFFFu;
  for (std::size_t i = 0; i < n; ++i) {
    crc ^= p[i];
    for (int b = 0; b < 8; ++b) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return ~crc;
}

void put_u64(uint8_t* p, uint64_t v) {
  for (int i = 0; i < 8; ++i) p[i] = static_cast<uint8_t>(v >> (8 * i));
}
uint64_t get_u64(const uint8_t* p) {
  uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= uint64_t(p[i]) << (8 * i);
  return v;
}
void fix_crc(uint8_t* p) {
  const uint32_t c = crc32(p, 60);
  for (int i = 0; i < 4; ++i) p[60 + i] = static_cast<uint8_t>(c >> (8 * i));
}

void use_model(dvo_model* m) {
  dvo_model_info info;
  if (dvo_model_get_info(m, &info) != DVO_OK) oracle_failure("get_info failed on an open model");
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = 1;
  dvo_arena_info arena;
  const dvo_status s = dvo_session_arena_size(m, &o, &arena);
  if (s != DVO_OK) {
    if (s != DVO_ERROR_OUT_OF_MEMORY) oracle_failure("arena_size refused a model that opened");
    return;
  }
  if (arena.arena_bytes < arena.lower_bound_bytes || arena.lower_bound_bytes < arena.persistent_bytes)
    oracle_failure("inconsistent arena figures");
  // Run frames only on small models (the micro seeds): a hostile header may describe a valid but
  // huge one, and golden-size models would cut the executions per second tenfold.
  if (arena.arena_bytes > (std::size_t(4) << 20) || info.weight_bytes > (std::size_t(128) << 10) ||
      info.width > 512 || info.height > 512)
    return;
  dvo_session* session = nullptr;
  if (dvo_session_create(m, &o, &session) != DVO_OK) return;
  static uint8_t pixels[512 * 512 * 3];
  for (std::size_t i = 0; i < sizeof(pixels); ++i) pixels[i] = static_cast<uint8_t>(i * 37u);
  const dvo_image img{pixels, info.width, info.height, 3 * info.width};
  dvo_frame_result r;
  for (int k = 0; k < 2; ++k) {
    if (dvo_session_push_frame(session, &img, &r) != DVO_OK) oracle_failure("a model-size frame was refused");
    if (r.depth_width != info.width || r.depth_height != info.height) oracle_failure("depth of the wrong size");
    volatile float sink = 0;
    for (int i = 0; i < r.depth_width * r.depth_height; ++i) sink = sink + r.depth[i];  // read it all
  }
  dvo_session_destroy(session);
}

void open_once(const uint8_t* data, std::size_t size) {
  // The runtime requires 64-byte aligned memory; libFuzzer's buffer is not.
  uint8_t* buf = static_cast<uint8_t*>(std::aligned_alloc(64, (size + 64) / 64 * 64));
  if (size) std::memcpy(buf, data, size);
  dvo_model* m = reinterpret_cast<dvo_model*>(uintptr_t(1));
  const dvo_status s = dvo_model_open_memory(buf, size, &m);
  if ((s == DVO_OK) != (m != nullptr)) oracle_failure("handle and status disagree");
  if (s == DVO_OK) {
    use_model(m);
    dvo_model_close(m);
  } else {
    if (s != DVO_ERROR_INVALID_MODEL && s != DVO_ERROR_UNSUPPORTED && s != DVO_ERROR_OUT_OF_MEMORY)
      oracle_failure("unexpected status");
    if (dvo_last_error()[0] == '\0') oracle_failure("refused without a message");
  }
  std::free(buf);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  open_once(data, size);
  if (size < 64) return 0;
  uint8_t* copy = static_cast<uint8_t*>(std::malloc(size));
  std::memcpy(copy, data, size);
  // Each fix-up is opened only when it changed the preamble (else it is the same input again).
  uint8_t before[64];
  std::memcpy(before, copy, 64);
  fix_crc(copy);
  if (std::memcmp(before, copy, 64) != 0) open_once(copy, size);
  std::memcpy(before, copy, 64);
  put_u64(copy + 48, size);  // file_size
  const uint64_t data_offset = get_u64(copy + 32);
  if (data_offset <= size) put_u64(copy + 40, size - data_offset);  // data_size
  fix_crc(copy);
  if (std::memcmp(before, copy, 64) != 0) open_once(copy, size);
  std::free(copy);
  return 0;
}
