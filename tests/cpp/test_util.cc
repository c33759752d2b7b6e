#include "test_util.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>

#include "dvo_model_generated.h"

namespace dvo_test {
namespace {

uint32_t crc32(const uint8_t* p, std::size_t n) {
  uint32_t crc = 0xFFFFFFFFu;
  for (std::size_t i = 0; i < n; ++i) {
    crc ^= p[i];
    for (int b = 0; b < 8; ++b) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return ~crc;
}

template <typename T>
void put_le(uint8_t* p, T v) {
  for (std::size_t i = 0; i < sizeof(T); ++i) p[i] = static_cast<uint8_t>(uint64_t(v) >> (8 * i));
}

template <typename T>
T get_le(const uint8_t* p) {
  T v = 0;
  for (std::size_t i = 0; i < sizeof(T); ++i) v |= static_cast<T>(p[i]) << (8 * i);
  return v;
}

GoldenSet load_golden() {
  const std::string dir = DVO_GOLDEN_DIR;
  std::ifstream in(dir + "/manifest.json");
  if (!in) {
    std::fprintf(stderr, "golden set missing: %s/manifest.json (run tests/golden/make_golden.py)\n", dir.c_str());
    std::abort();
  }
  const nlohmann::json j = nlohmann::json::parse(in);
  GoldenSet g;
  g.width = j.at("width");
  g.height = j.at("height");
  for (const auto& f : j.at("frames")) g.frames.push_back(read_file(dir + "/" + f.get<std::string>()));
  for (const auto& c : j.at("cases")) {
    GoldenCase gc;
    gc.name = c.at("name");
    gc.variant = c.at("variant");
    gc.pos_embed = c.at("pos_embed");
    gc.model_path = dir + "/" + c.at("model").get<std::string>();
    gc.expected_path = dir + "/" + c.at("expected").get<std::string>();
    gc.depth_floats = c.at("depth_floats");
    g.cases.push_back(gc);
  }
  return g;
}

}  // namespace

const GoldenSet& golden() {
  static const GoldenSet g = load_golden();
  return g;
}

std::vector<uint8_t> read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    std::fprintf(stderr, "cannot read %s\n", path.c_str());
    std::abort();
  }
  return std::vector<uint8_t>(std::istreambuf_iterator<char>(in), {});
}

std::vector<FrameExpect> load_expected(const GoldenCase& c, int frames) {
  const std::vector<uint8_t> bytes = read_file(c.expected_path);
  const std::size_t per_frame = std::size_t(c.depth_floats) + 6 + 16;
  if (bytes.size() != per_frame * frames * sizeof(float)) {
    std::fprintf(stderr, "%s: %zu bytes, expected %zu\n", c.expected_path.c_str(), bytes.size(),
                 per_frame * frames * sizeof(float));
    std::abort();
  }
  std::vector<FrameExpect> out(frames);
  const float* f = reinterpret_cast<const float*>(bytes.data());
  for (int i = 0; i < frames; ++i) {
    out[i].depth.assign(f, f + c.depth_floats);
    std::memcpy(out[i].pose6, f + c.depth_floats, sizeof(out[i].pose6));
    std::memcpy(out[i].pose, f + c.depth_floats + 6, sizeof(out[i].pose));
    f += per_frame;
  }
  return out;
}

AlignedBytes aligned_copy(const void* src, std::size_t size) {
  AlignedBytes b;
  b.data = std::unique_ptr<uint8_t, void (*)(void*)>(
      static_cast<uint8_t*>(std::aligned_alloc(DVO_ALIGNMENT, (size + DVO_ALIGNMENT) / DVO_ALIGNMENT * DVO_ALIGNMENT)),
      std::free);
  if (size) std::memcpy(b.data.get(), src, size);
  b.size = size;
  return b;
}

AlignedBytes read_file_aligned(const std::string& path) {
  const std::vector<uint8_t> v = read_file(path);
  return aligned_copy(v.data(), v.size());
}

double rel_l2(const float* a, const float* b, std::size_t n) {
  double num = 0, den = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double d = double(a[i]) - double(b[i]);
    num += d * d;
    den += double(b[i]) * double(b[i]);
  }
  return std::sqrt(num) / std::max(std::sqrt(den), 1e-30);
}

void fix_preamble_crc(uint8_t* file) { put_le<uint32_t>(file + 60, crc32(file, 60)); }

std::vector<uint8_t> rewrite_model(const std::vector<uint8_t>& src, const std::function<void(void*)>& edit, int major,
                                   int minor) {
  const uint64_t fb_off = get_le<uint64_t>(src.data() + 16);
  const uint64_t data_off = get_le<uint64_t>(src.data() + 32);
  const uint64_t data_size = get_le<uint64_t>(src.data() + 40);
  std::unique_ptr<dvo::fb::ModelT> model(dvo::fb::GetModel(src.data() + fb_off)->UnPack());
  edit(model.get());
  flatbuffers::FlatBufferBuilder builder;
  dvo::fb::FinishModelBuffer(builder, dvo::fb::Model::Pack(builder, model.get()));

  const uint64_t new_fb_size = builder.GetSize();
  const uint64_t new_data_off = (64 + new_fb_size + 63) / 64 * 64;
  std::vector<uint8_t> out(new_data_off + data_size, 0);
  std::memcpy(out.data(), "CROCODVO", 8);
  put_le<uint16_t>(out.data() + 8, uint16_t(major));
  put_le<uint16_t>(out.data() + 10, uint16_t(minor));
  put_le<uint32_t>(out.data() + 12, 64);
  put_le<uint64_t>(out.data() + 16, 64);
  put_le<uint64_t>(out.data() + 24, new_fb_size);
  put_le<uint64_t>(out.data() + 32, new_data_off);
  put_le<uint64_t>(out.data() + 40, data_size);
  put_le<uint64_t>(out.data() + 48, out.size());
  std::memcpy(out.data() + 64, builder.GetBufferPointer(), new_fb_size);
  std::memcpy(out.data() + new_data_off, src.data() + data_off, data_size);
  fix_preamble_crc(out.data());
  return out;
}

dvo_image image_of(const std::vector<uint8_t>& rgb, int width, int height) {
  return dvo_image{rgb.data(), width, height, 3 * width};
}

}  // namespace dvo_test
