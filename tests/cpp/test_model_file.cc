// Untrusted model files: every malformed input gets a clear status and message, never a crash.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstring>
#include <random>

#include "dvo_model_generated.h"
#include "test_util.h"

namespace dvo_test {
namespace {

// The DPT+adapters model exercises the most tensors.
const GoldenCase& rich_case() {
  for (const GoldenCase& c : golden().cases)
    if (c.variant == "dvo+dpt+ad") return c;
  return golden().cases[0];
}

struct Opened {
  dvo_status status;
  std::string message;
};

Opened open_bytes(const std::vector<uint8_t>& bytes) {
  AlignedBytes b = aligned_copy(bytes.data(), bytes.size());
  dvo_model* m = nullptr;
  Opened o{dvo_model_open_memory(b.get(), b.size, &m), dvo_last_error()};
  if (o.status == DVO_OK) {
    EXPECT_NE(m, nullptr);
  } else {
    EXPECT_EQ(m, nullptr);
  }
  dvo_model_close(m);
  return o;
}

void expect_refused(const std::vector<uint8_t>& bytes, dvo_status status, const char* message_part) {
  const Opened o = open_bytes(bytes);
  EXPECT_EQ(o.status, status) << o.message;
  EXPECT_NE(o.message.find(message_part), std::string::npos) << "message: " << o.message;
}

std::vector<uint8_t> original() { return read_file(rich_case().model_path); }

TEST(ModelFile, OpensTheGoldenFile) {
  EXPECT_EQ(open_bytes(original()).status, DVO_OK);
}

TEST(ModelFile, TruncatedAtEveryRegion) {
  const std::vector<uint8_t> f = original();
  for (std::size_t n : {std::size_t(0), std::size_t(7), std::size_t(63), std::size_t(64), std::size_t(100),
                        f.size() / 3, f.size() / 2, f.size() - 64, f.size() - 1}) {
    const std::vector<uint8_t> cut(f.begin(), f.begin() + static_cast<long>(n));
    const Opened o = open_bytes(cut);
    EXPECT_EQ(o.status, DVO_ERROR_INVALID_MODEL) << n << " bytes: " << o.message;
    EXPECT_FALSE(o.message.empty());
  }
  std::vector<uint8_t> longer = f;
  longer.push_back(0);
  expect_refused(longer, DVO_ERROR_INVALID_MODEL, "truncated or padded");
}

TEST(ModelFile, WrongMagic) {
  std::vector<uint8_t> f = original();
  f[0] = 'X';
  expect_refused(f, DVO_ERROR_INVALID_MODEL, "magic");
}

TEST(ModelFile, NewerMajorVersionIsRefusedByName) {
  std::vector<uint8_t> f = original();
  f[8] = DVO_FORMAT_VERSION_MAJOR + 1;
  f[10] = 3;
  fix_preamble_crc(f.data());
  expect_refused(f, DVO_ERROR_UNSUPPORTED, "version 2.3 is newer");
}

TEST(ModelFile, NewerMinorVersionOpens) {
  std::vector<uint8_t> f = original();
  f[10] = DVO_FORMAT_VERSION_MINOR + 5;
  fix_preamble_crc(f.data());
  EXPECT_EQ(open_bytes(f).status, DVO_OK);
}

TEST(ModelFile, PreambleChecksum) {
  std::vector<uint8_t> f = original();
  f[24] ^= 1;  // flatbuffer size, crc not updated
  expect_refused(f, DVO_ERROR_INVALID_MODEL, "checksum");
}

TEST(ModelFile, SectionsOutsideTheFile) {
  std::vector<uint8_t> f = original();
  f[47] = 0x10;  // data_size huge
  fix_preamble_crc(f.data());
  expect_refused(f, DVO_ERROR_INVALID_MODEL, "data section");
  f = original();
  f[31] = 0x01;  // flatbuffer size huge
  fix_preamble_crc(f.data());
  expect_refused(f, DVO_ERROR_INVALID_MODEL, "metadata section");
  f = original();
  f[32] += 8;  // data offset misaligned
  fix_preamble_crc(f.data());
  expect_refused(f, DVO_ERROR_INVALID_MODEL, "data section");
}

TEST(ModelFile, CorruptedFlatbufferOffsetsNeverCrash) {
  const std::vector<uint8_t> f = original();
  // The root offset itself, then random bytes all over the metadata.
  std::vector<uint8_t> g = f;
  g[64] = 0xFF;
  g[65] = 0xFF;
  g[66] = 0xFF;
  expect_refused(g, DVO_ERROR_INVALID_MODEL, "verification");
  const uint64_t fb_size = f[24] | (uint64_t(f[25]) << 8) | (uint64_t(f[26]) << 16);
  std::mt19937 rng(1234);
  int refused = 0;
  for (int trial = 0; trial < 300; ++trial) {
    g = f;
    for (int k = 0; k < 4; ++k) g[64 + rng() % fb_size] = static_cast<uint8_t>(rng());
    const Opened o = open_bytes(g);
    if (o.status != DVO_OK) {
      ++refused;
      EXPECT_TRUE(o.status == DVO_ERROR_INVALID_MODEL || o.status == DVO_ERROR_UNSUPPORTED) << o.message;
      EXPECT_FALSE(o.message.empty());
    }
  }
  EXPECT_GT(refused, 30) << "random metadata corruption should mostly be caught";
}

using Edit = std::function<void(dvo::fb::ModelT*)>;
std::vector<uint8_t> edited(const Edit& e) {
  return rewrite_model(original(), [&](void* m) { e(static_cast<dvo::fb::ModelT*>(m)); });
}

dvo::fb::TensorT* tensor_named(dvo::fb::ModelT* m, const std::string& name) {
  for (auto& t : m->tensors)
    if (t->name == name) return t.get();
  ADD_FAILURE() << "no tensor " << name;
  return m->tensors[0].get();
}

TEST(ModelFile, RewriterRoundTripOpens) {
  EXPECT_EQ(open_bytes(edited([](dvo::fb::ModelT*) {})).status, DVO_OK);
}

TEST(ModelFile, WrongTensorShapeIsNamed) {
  expect_refused(edited([](dvo::fb::ModelT* m) {
                   auto* t = tensor_named(m, "enc_blocks.1.attn.qkv.weight");
                   std::swap(t->shape[0], t->shape[1]);
                 }),
                 DVO_ERROR_INVALID_MODEL, "'enc_blocks.1.attn.qkv.weight' has shape");
}

TEST(ModelFile, MissingTensorIsNamed) {
  expect_refused(edited([](dvo::fb::ModelT* m) {
                   auto& v = m->tensors;
                   v.erase(std::remove_if(v.begin(), v.end(),
                                          [](const auto& t) { return t->name == "dec_blocks.0.norm_y.bias"; }),
                           v.end());
                 }),
                 DVO_ERROR_INVALID_MODEL, "missing tensor 'dec_blocks.0.norm_y.bias'");
}

TEST(ModelFile, UnexpectedTensorIsNamed) {
  expect_refused(edited([](dvo::fb::ModelT* m) {
                   auto t = std::make_unique<dvo::fb::TensorT>(*m->tensors[1]);
                   t->name = "mask_token";
                   m->tensors.push_back(std::move(t));
                 }),
                 DVO_ERROR_INVALID_MODEL, "unexpected tensor 'mask_token'");
}

TEST(ModelFile, DuplicateTensor) {
  expect_refused(edited([](dvo::fb::ModelT* m) {
                   m->tensors.push_back(std::make_unique<dvo::fb::TensorT>(*m->tensors[2]));
                 }),
                 DVO_ERROR_INVALID_MODEL, "appears twice");
}

TEST(ModelFile, TensorBytesPastTheEnd) {
  expect_refused(edited([](dvo::fb::ModelT* m) { m->tensors.back()->data_offset += 1u << 20; }),
                 DVO_ERROR_INVALID_MODEL, "past the data section");
  expect_refused(edited([](dvo::fb::ModelT* m) { m->tensors[3]->data_offset += 4; }), DVO_ERROR_INVALID_MODEL,
                 "misaligned");
  expect_refused(edited([](dvo::fb::ModelT* m) { m->tensors[3]->data_size -= 4; }), DVO_ERROR_INVALID_MODEL,
                 "data bytes");
  expect_refused(edited([](dvo::fb::ModelT* m) { m->tensors[3]->shape[0] = -4; }), DVO_ERROR_INVALID_MODEL,
                 "invalid dimension");
}

TEST(ModelFile, QuantisedTensorIsUnsupportedForNow) {
  expect_refused(edited([](dvo::fb::ModelT* m) {
                   auto* t = tensor_named(m, "pose_head.fc2.weight");
                   t->dtype = dvo::fb::DType::I8;
                   t->data_size /= 4;
                 }),
                 DVO_ERROR_UNSUPPORTED, "pose_head.fc2.weight");
}

TEST(ModelFile, InconsistentHyperParameters) {
  struct Case {
    const char* what;
    Edit edit;
    const char* message;
  } cases[] = {
      {"heads do not divide", [](dvo::fb::ModelT* m) { m->hparams->enc_heads = 5; }, "does not divide"},
      {"zero depth", [](dvo::fb::ModelT* m) { m->hparams->dec_depth = 0; }, "dec_depth"},
      {"resolution", [](dvo::fb::ModelT* m) { m->hparams->img_width += 3; }, "multiple of patch"},
      {"hook", [](dvo::fb::ModelT* m) { m->hparams->dpt_hooks[2] = 99; }, "dpt_hooks"},
      {"hook count", [](dvo::fb::ModelT* m) { m->hparams->dpt_hooks.pop_back(); }, "4 indices"},
      {"depth range", [](dvo::fb::ModelT* m) { m->hparams->min_depth = 1000; }, "min_depth"},
      {"std", [](dvo::fb::ModelT* m) { m->hparams->std[1] = 0; }, "std"},
      {"nan eps", [](dvo::fb::ModelT* m) { m->hparams->norm_eps = std::nanf(""); }, "norm_eps"},
      {"huge width", [](dvo::fb::ModelT* m) { m->hparams->enc_dim = 1 << 30; }, "enc_dim"},
      {"pos embed enum", [](dvo::fb::ModelT* m) { m->hparams->pos_embed = static_cast<dvo::fb::PosEmbed>(9); },
       "positional embedding"},
  };
  for (const Case& c : cases) {
    const Opened o = open_bytes(edited(c.edit));
    EXPECT_NE(o.status, DVO_OK) << c.what;
    EXPECT_NE(o.message.find(c.message), std::string::npos) << c.what << ": " << o.message;
  }
}

TEST(ModelFile, FileErrors) {
  dvo_model* m = nullptr;
  EXPECT_EQ(dvo_model_open_file("/nonexistent/model.dvo", &m), DVO_ERROR_IO);
  EXPECT_NE(std::strstr(dvo_last_error(), "/nonexistent/model.dvo"), nullptr);
  EXPECT_EQ(dvo_model_open_file("/tmp", &m), DVO_ERROR_IO);
  EXPECT_EQ(m, nullptr);
  // A truncated file on disk goes through the mmap path.
  const std::vector<uint8_t> f = original();
  const std::string path = ::testing::TempDir() + "/truncated.dvo";
  FILE* out = std::fopen(path.c_str(), "wb");
  ASSERT_NE(out, nullptr);
  std::fwrite(f.data(), 1, f.size() / 2, out);
  std::fclose(out);
  EXPECT_EQ(dvo_model_open_file(path.c_str(), &m), DVO_ERROR_INVALID_MODEL);
  EXPECT_NE(std::strstr(dvo_last_error(), "truncated.dvo"), nullptr) << dvo_last_error();
}

TEST(ModelFile, MisalignedMemoryIsRefused) {
  const std::vector<uint8_t> f = original();
  AlignedBytes b = aligned_copy(nullptr, 0);
  b = aligned_copy(std::vector<uint8_t>(f.size() + 64).data(), f.size() + 64);
  std::memcpy(b.get() + 4, f.data(), f.size());
  dvo_model* m = nullptr;
  EXPECT_EQ(dvo_model_open_memory(b.get() + 4, f.size(), &m), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_NE(std::strstr(dvo_last_error(), "aligned"), nullptr);
}

}  // namespace
}  // namespace dvo_test
