// Untrusted model files: every malformed input gets a clear status and message, never a crash.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>

#include <algorithm>
#include <climits>
#include <unistd.h>

#include "dvo_model_generated.h"
#include "model_file.h"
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

TEST(ModelFile, Int8TensorNeedsValidPerChannelScales) {
  auto to_int8 = [](dvo::fb::ModelT* m) {
    auto* t = tensor_named(m, "pose_head.fc2.weight");
    t->dtype = dvo::fb::DType::I8;
    t->data_size /= 4;
    return t;
  };
  expect_refused(edited([&](dvo::fb::ModelT* m) { to_int8(m); }), DVO_ERROR_INVALID_MODEL,
                 "'pose_head.fc2.weight' needs 6 per-output-channel scales");
  expect_refused(edited([&](dvo::fb::ModelT* m) {
                   auto* t = to_int8(m);
                   t->quant = std::make_unique<dvo::fb::QuantizationT>();
                   t->quant->axis = 0;
                   t->quant->scale = {0.1f, 0.1f, -0.2f, 0.1f, 0.1f, 0.1f};
                 }),
                 DVO_ERROR_INVALID_MODEL, "-0.2");
  expect_refused(edited([&](dvo::fb::ModelT* m) {
                   auto* t = to_int8(m);
                   t->quant = std::make_unique<dvo::fb::QuantizationT>();
                   t->quant->axis = 0;
                   t->quant->scale.assign(6, 0.01f);
                   t->quant->zero_point.assign(6, 3);
                 }),
                 DVO_ERROR_UNSUPPORTED, "asymmetric");
  // A well-formed int8 tensor opens.
  EXPECT_EQ(open_bytes(edited([&](dvo::fb::ModelT* m) {
              auto* t = to_int8(m);
              t->quant = std::make_unique<dvo::fb::QuantizationT>();
              t->quant->axis = 0;
              t->quant->scale.assign(6, 0.01f);
            })).status,
            DVO_OK);
}

TEST(ModelFile, NormsMustBeFp32AndUnpacked) {
  expect_refused(edited([](dvo::fb::ModelT* m) {
                   auto* t = tensor_named(m, "enc_norm.weight");
                   t->dtype = dvo::fb::DType::F16;
                   t->data_size /= 2;
                 }),
                 DVO_ERROR_UNSUPPORTED, "'enc_norm.weight' has dtype");
  expect_refused(edited([](dvo::fb::ModelT* m) { tensor_named(m, "enc_norm.bias")->packing = dvo::fb::Packing::X86Vnni; }),
                 DVO_ERROR_INVALID_MODEL, "'enc_norm.bias' is packed");
}

TEST(ModelFile, PackedLayerNotOfItsFamilysLengthIsRefused) {
  // A layer packed for another family is unpacked and repacked at open, but only when its bytes
  // are that family's layout: arm_dotprod lays the 6 outputs of fc2 in one 16-column panel.
  const std::vector<uint8_t> f =
      edited([](dvo::fb::ModelT* m) { tensor_named(m, "pose_head.fc2.weight")->packing = dvo::fb::Packing::ArmDotprod; });
  AlignedBytes b = aligned_copy(f.data(), f.size());
  for (dvo_kernels k : {DVO_KERNELS_REFERENCE, DVO_KERNELS_AUTO}) {
    dvo_model_options o = dvo_model_default_options();
    o.kernels = k;
    dvo_model* m = nullptr;
    EXPECT_EQ(dvo_model_open_memory_ex(b.get(), b.size, &o, &m), DVO_ERROR_INVALID_MODEL);
    EXPECT_NE(std::strstr(dvo_last_error(), "'pose_head.fc2.weight' is packed for arm_dotprod in"), nullptr)
        << dvo_last_error();
  }
}

TEST(ModelFile, PackedTensorShorterThanItsElementsIsRefused) {
  // Packed layouts may pad, never shrink: fewer bytes than elements is a corrupt file.
  expect_refused(edited([](dvo::fb::ModelT* m) {
                   auto* t = tensor_named(m, "enc_blocks.0.mlp.fc1.weight");
                   t->packing = dvo::fb::Packing::X86Vnni;
                   t->data_size -= 64;
                 }),
                 DVO_ERROR_INVALID_MODEL, "'enc_blocks.0.mlp.fc1.weight'");
}

TEST(ModelFile, KernelFamilyChoice) {
  const std::string path = rich_case().model_path;
  dvo_model_options o = dvo_model_default_options();
  EXPECT_EQ(o.kernels, DVO_KERNELS_AUTO);
  o.kernels = DVO_KERNELS_REFERENCE;
  ModelHandle ref;
  ASSERT_EQ(dvo_model_open_file_ex(path.c_str(), &o, &ref.m), DVO_OK) << dvo_last_error();
  dvo_model_info info;
  ASSERT_EQ(dvo_model_get_info(ref.m, &info), DVO_OK);
  EXPECT_STREQ(info.kernels, "reference");
  EXPECT_EQ(info.layers_packed_at_load, 0) << "the reference family reads the file in place";
  EXPECT_EQ(info.packed_bytes, 0u);
  EXPECT_GT(info.load_ms, 0.0);

  o.kernels = static_cast<dvo_kernels>(42);
  dvo_model* m = nullptr;
  EXPECT_EQ(dvo_model_open_file_ex(path.c_str(), &o, &m), DVO_ERROR_INVALID_ARGUMENT);
#if defined(__x86_64__)
  o.kernels = DVO_KERNELS_ARM_DOTPROD;
  EXPECT_EQ(dvo_model_open_file_ex(path.c_str(), &o, &m), DVO_ERROR_UNSUPPORTED);
  EXPECT_NE(std::strstr(dvo_last_error(), "arm_dotprod"), nullptr) << dvo_last_error();
#endif
  EXPECT_EQ(m, nullptr);
}

TEST(ModelFile, KernelFamilyFromEnvironment) {
  const std::string path = rich_case().model_path;
  const char* old = std::getenv("DVO_KERNELS");
  const std::string saved = old ? old : "";
  setenv("DVO_KERNELS", "no_such_family", 1);
  dvo_model* m = nullptr;
  EXPECT_EQ(dvo_model_open_file(path.c_str(), &m), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_NE(std::strstr(dvo_last_error(), "DVO_KERNELS=no_such_family"), nullptr) << dvo_last_error();
  setenv("DVO_KERNELS", "reference", 1);
  ModelHandle ok;
  ASSERT_EQ(dvo_model_open_file(path.c_str(), &ok.m), DVO_OK);
  dvo_model_info info;
  ASSERT_EQ(dvo_model_get_info(ok.m, &info), DVO_OK);
  EXPECT_STREQ(info.kernels, "reference");
  if (old)
    setenv("DVO_KERNELS", saved.c_str(), 1);
  else
    unsetenv("DVO_KERNELS");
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

// Resident pages of the model file's mapping (/proc/self/smaps: the Rss of every mapping of
// `path`), in bytes; -1 without /proc.
long long mapped_file_rss(const std::string& path) {
  FILE* f = std::fopen("/proc/self/smaps", "r");
  if (!f) return -1;
  char real[PATH_MAX];
  const std::string want = realpath(path.c_str(), real) ? real : path;
  char line[4096];
  bool inside = false;
  long long kib = 0;
  while (std::fgets(line, sizeof(line), f)) {
    unsigned long lo, hi;
    char perms[8];
    int name_at = 0;
    if (std::sscanf(line, "%lx-%lx %7s %*s %*s %*s %n", &lo, &hi, perms, &name_at) == 3 && name_at > 0) {
      std::string name(line + name_at);
      while (!name.empty() && (name.back() == '\n' || name.back() == ' ')) name.pop_back();
      inside = name == want;
    } else if (inside && std::strncmp(line, "Rss:", 4) == 0) {
      kib += std::atoll(line + 4);
    }
  }
  std::fclose(f);
  return kib * 1024;
}

// What the open reads only to verify or to repack does not stay resident (model_file.cc
// release_pages): right after the open, the mapping of the bundled fp32 file (every weight scanned,
// the Linear ones repacked on every family but the reference) holds the pages that are not wholly
// inside one tensor (the preamble, the metadata, pages tensors share) and at most a tenth of the
// file more (what the binder reads of the weights it uses in place); without the release it would
// hold the whole file. The frames then run as from a copy in memory, which releases nothing.
TEST(ModelFile, PagesOfARepackedFileAreReleased) {
  const long long page = sysconf(_SC_PAGESIZE);
  const std::string zoo = std::string(DVO_GOLDEN_DIR) + "/../../models/zoo/";
  for (const std::string& path : {zoo + "crocodvo-small-trained.dvo"}) {
    SCOPED_TRACE(path);
    const AlignedBytes bytes = read_file_aligned(path);
    const long long file_pages = (static_cast<long long>(bytes.size) + page - 1) / page;
    // The pages wholly inside a tensor, from the file's own layout (file offset = mapping offset).
    long long inside = 0;
    {
      dvo::ModelFile layout;
      ASSERT_EQ(layout.open_memory(bytes.data.get(), bytes.size), DVO_OK) << dvo_last_error();
      for (const dvo::TensorRecord& t : layout.tensors()) {
        const long long begin = t.data - bytes.data.get(), end = begin + static_cast<long long>(t.bytes);
        inside += std::max(0LL, end / page - (begin + page - 1) / page);
      }
    }
    ModelHandle file;
    ASSERT_EQ(dvo_model_open_file(path.c_str(), &file.m), DVO_OK) << dvo_last_error();
    dvo_model_info info;
    ASSERT_EQ(dvo_model_get_info(file.m, &info), DVO_OK);
    const long long rss = mapped_file_rss(path);
    if (rss < 0) GTEST_SKIP() << "no /proc/self/smaps";
    ASSERT_LT(file_pages - inside + file_pages / 10, file_pages / 2) << "the bound would say nothing";
    EXPECT_LE(rss, (file_pages - inside + file_pages / 10) * page)
        << "resident " << rss << " of " << bytes.size << " bytes right after the open (" << inside << " of "
        << file_pages << " pages inside tensors; kernels " << info.kernels << ")";

    ModelHandle memory;
    ASSERT_EQ(dvo_model_open_memory(bytes.data.get(), bytes.size, &memory.m), DVO_OK) << dvo_last_error();
    dvo_session_options o = dvo_session_default_options();
    SessionHandle a, b;
    ASSERT_EQ(dvo_session_create(file.m, &o, &a.s), DVO_OK) << dvo_last_error();
    ASSERT_EQ(dvo_session_create(memory.m, &o, &b.s), DVO_OK) << dvo_last_error();
    std::mt19937 rng(11);
    std::vector<uint8_t> rgb(std::size_t(info.width) * info.height * 3);
    for (int frame = 0; frame < 3; ++frame) {
      for (uint8_t& v : rgb) v = static_cast<uint8_t>(rng());
      const dvo_image img = image_of(rgb, info.width, info.height);
      dvo_frame_result ra, rb;
      ASSERT_EQ(dvo_session_push_frame(a.s, &img, &ra), DVO_OK) << dvo_last_error();
      ASSERT_EQ(dvo_session_push_frame(b.s, &img, &rb), DVO_OK) << dvo_last_error();
      for (int y = 0; y < ra.depth_height; ++y)
        ASSERT_EQ(0, std::memcmp(ra.depth + std::size_t(y) * ra.depth_stride, rb.depth + std::size_t(y) * rb.depth_stride,
                                 sizeof(float) * ra.depth_width));
      ASSERT_EQ(0, std::memcmp(ra.pose, rb.pose, sizeof(ra.pose)));
    }
  }
}

}  // namespace
}  // namespace dvo_test
