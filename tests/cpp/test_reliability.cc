// Reliability (docs/RELIABILITY.md): the model-file checks added on top of test_model_file.cc,
// hostile frames, refused frames and resets mid-stream, one model shared by sessions on several
// threads.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <limits>
#include <thread>

#include "dvo_model_generated.h"
#include "model_file.h"
#include "reliability_util.h"

namespace dvo_test {
namespace {

// ---- model files -------------------------------------------------------------------------------

struct Opened {
  dvo_status status;
  std::string message;
};

Opened open_bytes(const std::vector<uint8_t>& bytes) {
  AlignedBytes b = aligned_copy(bytes.data(), bytes.size());
  dvo_model* m = nullptr;
  Opened o{dvo_model_open_memory(b.get(), b.size, &m), dvo_last_error()};
  EXPECT_EQ(o.status == DVO_OK, m != nullptr);
  dvo_model_close(m);
  return o;
}

#define EXPECT_REFUSED(bytes, want_status, message_part)                                           \
  do {                                                                                             \
    const Opened o_ = open_bytes(bytes);                                                           \
    EXPECT_EQ(o_.status, want_status) << o_.message;                                               \
    EXPECT_NE(o_.message.find(message_part), std::string::npos) << "message: " << o_.message;     \
  } while (0)

std::vector<uint8_t> model_bytes(const std::string& case_name) { return read_file(golden_case(case_name).model_path); }

using Edit = std::function<void(dvo::fb::ModelT*)>;
std::vector<uint8_t> edited(const std::string& case_name, const Edit& e, int minor = DVO_FORMAT_VERSION_MINOR) {
  return rewrite_model(model_bytes(case_name), [&](void* m) { e(static_cast<dvo::fb::ModelT*>(m)); },
                       DVO_FORMAT_VERSION_MAJOR, minor);
}

dvo::fb::TensorT* tensor_named(dvo::fb::ModelT* m, const std::string& name) {
  for (auto& t : m->tensors)
    if (t->name == name) return t.get();
  ADD_FAILURE() << "no tensor " << name;
  return m->tensors[0].get();
}

template <typename T>
void put_le(uint8_t* p, T v) {
  for (std::size_t i = 0; i < sizeof(T); ++i) p[i] = static_cast<uint8_t>(uint64_t(v) >> (8 * i));
}
uint64_t get_u64(const uint8_t* p) {
  uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= uint64_t(p[i]) << (8 * i);
  return v;
}

// Byte offset in the file of element `index` of tensor `name` (fp32).
std::size_t element_offset(const std::vector<uint8_t>& f, const std::string& name, std::size_t index) {
  const dvo::fb::Model* m = dvo::fb::GetModel(f.data() + get_u64(f.data() + 16));
  for (const dvo::fb::Tensor* t : *m->tensors())
    if (t->name()->str() == name) return get_u64(f.data() + 32) + t->data_offset() + 4 * index;
  ADD_FAILURE() << "no tensor " << name;
  return 0;
}

void set_float(std::vector<uint8_t>& f, std::size_t at, float v) { std::memcpy(f.data() + at, &v, 4); }

TEST(ModelHardening, DataSectionMustEndAtTheEndOfTheFile) {
  std::vector<uint8_t> f = model_bytes("dvo_dpt_ad-cosine");
  put_le<uint64_t>(f.data() + 40, get_u64(f.data() + 40) - 64);  // data_size 64 bytes short
  fix_preamble_crc(f.data());
  EXPECT_REFUSED(f, DVO_ERROR_INVALID_MODEL, "does not end at the end of the file");
}

TEST(ModelHardening, UndefinedPreambleFlagsAreRefused) {
  std::vector<uint8_t> f = model_bytes("dvo-cosine");
  f[56] = 0x01;
  fix_preamble_crc(f.data());
  EXPECT_REFUSED(f, DVO_ERROR_INVALID_MODEL, "flags 0x1");
  // A later minor may define flags this runtime does not know: unsupported, not corrupt.
  f[10] = DVO_FORMAT_VERSION_MINOR + 1;
  fix_preamble_crc(f.data());
  EXPECT_REFUSED(f, DVO_ERROR_UNSUPPORTED, "flags 0x1");
}

TEST(ModelHardening, NonFiniteOrHugeWeightsAreRefusedByName) {
  const std::vector<uint8_t> orig = model_bytes("dvo_dpt_ad-rope");
  const std::string name = "enc_blocks.1.attn.qkv.weight";
  const std::size_t at = element_offset(orig, name, 5);
  struct Case {
    float value;
    const char* message;
  } cases[] = {
      {std::numeric_limits<float>::quiet_NaN(), "nan at element 5"},
      {std::numeric_limits<float>::infinity(), "inf at element 5"},
      {-std::numeric_limits<float>::infinity(), "-inf at element 5"},
      {1e30f, "1e+30 at element 5"},
      {std::nextafter(65504.0f, 1e9f), "at element 5"},
      {-70000.0f, "-70000 at element 5"},
  };
  for (const Case& c : cases) {
    std::vector<uint8_t> f = orig;
    set_float(f, at, c.value);
    EXPECT_REFUSED(f, DVO_ERROR_INVALID_MODEL, "'" + name + "' holds");
    EXPECT_REFUSED(f, DVO_ERROR_INVALID_MODEL, c.message);
  }
  // The limits themselves are weights.
  for (float ok : {65504.0f, -65504.0f, 0.0f, -0.0f, 1e-45f}) {
    std::vector<uint8_t> f = orig;
    set_float(f, at, ok);
    EXPECT_EQ(open_bytes(f).status, DVO_OK) << ok;
  }
  // One flipped bit in the top of a weight's exponent: every weight of every tensor of this
  // model, flipped in turn at bit 30, is caught (they all lie above 2^-48 in magnitude).
  const dvo::fb::Model* m = dvo::fb::GetModel(orig.data() + 64);
  int flips = 0;
  for (const dvo::fb::Tensor* t : *m->tensors()) {
    std::vector<uint8_t> f = orig;
    const std::size_t off = element_offset(orig, t->name()->str(), 0);
    uint32_t bits;
    std::memcpy(&bits, f.data() + off, 4);
    float v;
    std::memcpy(&v, &bits, 4);
    if (std::fabs(v) < std::ldexp(1.0f, -48) || (bits & 0x40000000u)) continue;
    bits ^= 0x40000000u;
    std::memcpy(f.data() + off, &bits, 4);
    EXPECT_REFUSED(f, DVO_ERROR_INVALID_MODEL, t->name()->str());
    ++flips;
  }
  EXPECT_GT(flips, 50);
}

// fuzz_model_open found this: the verifier checks only 4-byte alignment of a vector's length,
// so an offset moved by 4 puts a tensor's int64 shape at 4 mod 8, and reading it was a misaligned
// load (UBSan: "load of misaligned address ... for type 'const long'"). The file must be refused
// before the shape is read. (Regression input: tests/fuzz/corpus/model_open/regress-misaligned-shape.)
TEST(ModelHardening, MisalignedShapeVectorIsRefused) {
  std::vector<uint8_t> f = model_bytes("dvo-cosine");
  const uint64_t fb_offset = get_u64(f.data() + 16);
  const dvo::fb::Model* m = dvo::fb::GetModel(f.data() + fb_offset);
  const dvo::fb::Tensor* t = nullptr;
  for (const dvo::fb::Tensor* x : *m->tensors())
    if (x->name()->str() == "pose_head.fc2.weight") t = x;
  ASSERT_NE(t, nullptr);
  ASSERT_EQ(t->shape()->size(), 2u);
  ASSERT_EQ(t->shape()->Get(0), 6);  // becomes the moved vector's length: 6 elements, in bounds
  ASSERT_EQ(reinterpret_cast<uintptr_t>(t->shape()->Data()) % 8, 0u) << "the builder aligns it";
  // The table starts with an int32 back to its vtable, which holds each field's offset in the
  // table (u16); the shape field is a uoffset from itself to the vector: point it 4 bytes on.
  const std::size_t table = std::size_t(reinterpret_cast<const uint8_t*>(t) - f.data());
  int32_t to_vtable;
  std::memcpy(&to_vtable, f.data() + table, 4);
  uint16_t field;
  std::memcpy(&field, f.data() + table - to_vtable + dvo::fb::Tensor::VT_SHAPE, 2);
  ASSERT_NE(field, 0);
  uint32_t off;
  std::memcpy(&off, f.data() + table + field, 4);
  put_le<uint32_t>(f.data() + table + field, off + 4);
  fix_preamble_crc(f.data());
  EXPECT_REFUSED(f, DVO_ERROR_INVALID_MODEL, "'pose_head.fc2.weight': its shape vector is misaligned");
}

// An int8 copy of pose_head.fc2.weight ([6, 12]) with quantisation parameters `q`.
std::vector<uint8_t> with_quant(const std::function<void(dvo::fb::QuantizationT*)>& q,
                                dvo::fb::DType dtype = dvo::fb::DType::I8) {
  return edited("dvo-cosine", [&](dvo::fb::ModelT* m) {
    auto* t = tensor_named(m, "pose_head.fc2.weight");
    t->dtype = dtype;
    if (dtype == dvo::fb::DType::I8) t->data_size /= 4;
    t->quant = std::make_unique<dvo::fb::QuantizationT>();
    q(t->quant.get());
  });
}

// The container checks alone (model_file.cc), whatever the weight binder then makes of the tensor.
Opened open_container(const std::vector<uint8_t>& bytes) {
  AlignedBytes b = aligned_copy(bytes.data(), bytes.size());
  dvo::ModelFile file;
  const dvo_status s = file.open_memory(b.get(), b.size);
  return Opened{s, dvo_last_error()};
}

TEST(ModelHardening, QuantisationTables) {
  using Q = dvo::fb::QuantizationT;
  // Well-formed tables pass the file checks (what the binder accepts is its own business).
  for (auto ok : std::vector<std::function<void(Q*)>>{
           [](Q* q) { q->axis = -1, q->scale = {0.05f}, q->zero_point = {3}; },
           [](Q* q) { q->axis = -1, q->scale = {0.05f}; },
           [](Q* q) { q->axis = 0, q->scale = {1, 2, 3, 4, 5, 6}, q->zero_point = {0, 0, 0, 0, -128, 127}; },
           [](Q* q) { q->axis = 1, q->scale = std::vector<float>(12, 0.5f); },
       }) {
    const Opened o = open_container(with_quant(ok));
    EXPECT_EQ(o.status, DVO_OK) << o.message;
    // Through the C API the model is refused or accepted by the binder, never crashes.
    const Opened api = open_bytes(with_quant(ok));
    EXPECT_TRUE(api.status == DVO_OK || api.status == DVO_ERROR_UNSUPPORTED || api.status == DVO_ERROR_INVALID_MODEL);
  }

  struct Bad {
    const char* what;
    std::function<void(Q*)> q;
    const char* message;
  } bad[] = {
      {"no scale", [](Q* q) { q->axis = -1; }, "0 quantisation scales for axis -1, expected 1"},
      {"two scales per tensor", [](Q* q) { q->axis = -1, q->scale = {1, 2}; }, "2 quantisation scales"},
      {"short per-channel", [](Q* q) { q->axis = 0, q->scale = {1, 2, 3, 4, 5}; }, "5 quantisation scales for axis 0, expected 6"},
      {"long per-channel", [](Q* q) { q->axis = 1, q->scale = std::vector<float>(13, 1); }, "expected 12"},
      {"axis past the rank", [](Q* q) { q->axis = 2, q->scale = {1}; }, "axis 2 is outside"},
      {"negative axis", [](Q* q) { q->axis = -2, q->scale = {1}; }, "axis -2 is outside"},
      {"zero scale", [](Q* q) { q->scale = {0.0f}; }, "scale[0] = 0"},
      {"negative scale", [](Q* q) { q->axis = 0, q->scale = {1, 1, 1, -1, 1, 1}; }, "scale[3] = -1"},
      {"nan scale", [](Q* q) { q->scale = {std::nanf("")}; }, "must be finite"},
      {"inf scale", [](Q* q) { q->scale = {INFINITY}; }, "must be finite"},
      {"zero points vs scales", [](Q* q) { q->axis = 0, q->scale = {1, 1, 1, 1, 1, 1}, q->zero_point = {0}; },
       "1 zero points for axis 0, expected 6"},
      {"zero point out of int8", [](Q* q) { q->scale = {1}, q->zero_point = {200}; }, "zero_point[0] = 200"},
      {"zero point below int8", [](Q* q) { q->scale = {1}, q->zero_point = {-129}; }, "outside [-128, 127]"},
      {"nan input scale", [](Q* q) { q->scale = {1}, q->input_scale = std::nanf(""); }, "input_scale nan"},
      {"negative input scale", [](Q* q) { q->scale = {1}, q->input_scale = -2; }, "input_scale -2"},
  };
  for (const Bad& b : bad) {
    SCOPED_TRACE(b.what);
    const Opened o = open_container(with_quant(b.q));
    EXPECT_EQ(o.status, DVO_ERROR_INVALID_MODEL) << o.message;
    EXPECT_NE(o.message.find(b.message), std::string::npos) << o.message;
    EXPECT_REFUSED(with_quant(b.q), DVO_ERROR_INVALID_MODEL, b.message);
  }
  // Quantisation parameters on a float tensor are inconsistent.
  EXPECT_REFUSED(with_quant([](Q* q) { q->scale = {1}; }, dvo::fb::DType::F32), DVO_ERROR_INVALID_MODEL,
                 "floating point but carries quantisation");
}

// What a session refuses before any arena exists: the model opens (nothing in it is inconsistent),
// and planning names the first buffer above the runtime's 2^31-1 elements.
Opened plan_bytes(const std::vector<uint8_t>& bytes) {
  AlignedBytes b = aligned_copy(bytes.data(), bytes.size());
  ModelHandle model;
  const dvo_status open = dvo_model_open_memory(b.get(), b.size, &model.m);
  EXPECT_EQ(open, DVO_OK) << dvo_last_error();
  if (open != DVO_OK) return Opened{open, dvo_last_error()};
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = 1;
  dvo_arena_info info;
  Opened sized{dvo_session_arena_size(model.m, &o, &info), dvo_last_error()};
  dvo_session* s = nullptr;
  const dvo_status created = dvo_session_create(model.m, &o, &s);
  EXPECT_EQ(created, sized.status) << "dvo_session_create and dvo_session_arena_size plan alike";
  EXPECT_EQ(std::string(dvo_last_error()), sized.message);
  EXPECT_EQ(s, nullptr);
  dvo_session_destroy(s);
  return sized;
}

TEST(ModelHardening, DerivedSizesAreBoundedBeforeAnythingIsPlanned) {
  // RoPE models carry no tensor sized by the resolution, so only these checks stand between a
  // hostile header and sizes that wrap. Each field is within its per-field cap. Buffers are
  // bounded by the memory plan (at session creation), the rest by the hyper-parameter checks (at
  // open).
  struct Case {
    const char* what;
    const char* model;
    Edit edit;
    const char* message;
  };
  const Case planned[] = {
      // 8192 x 8192 tokens of a 24-wide encoder: the qkv buffer is 2^26 x 72 = 4831838208 floats.
      // (The patch embedding and the linear head are reshaped for patch size 1 so that it binds.)
      {"8192x8192 at patch 1", "dvo-rope",
       [](dvo::fb::ModelT* m) {
         m->hparams->patch_size = 1;
         m->hparams->img_height = m->hparams->img_width = 8192;
         dvo::fb::TensorT* w = tensor_named(m, "patch_embed.proj.weight");
         w->shape = {m->hparams->enc_dim, 1, 1, 3};
         w->data_size = uint64_t(m->hparams->enc_dim) * 3 * sizeof(float);
         dvo::fb::TensorT* head = tensor_named(m, "depth_head.proj.weight");  // one value per patch
         head->shape = {1, m->hparams->dec_dim};
         head->data_size = uint64_t(m->hparams->dec_dim) * sizeof(float);
         tensor_named(m, "depth_head.proj.bias")->shape = {1};
         tensor_named(m, "depth_head.proj.bias")->data_size = sizeof(float);
       },
       "the buffer 'block.qkv' needs 19327352832 bytes (4831838208 four-byte elements)"},
  };
  for (const Case& c : planned) {
    SCOPED_TRACE(c.what);
    const Opened o = plan_bytes(edited(c.model, c.edit));
    EXPECT_EQ(o.status, DVO_ERROR_INVALID_MODEL) << o.message;
    EXPECT_NE(o.message.find(c.message), std::string::npos) << o.message;
    EXPECT_NE(o.message.find("above this runtime's 2^31-1 elements per buffer"), std::string::npos) << o.message;
  }
  const Case opened[] = {
      {"RoPE angles", "dvo-rope", [](dvo::fb::ModelT* m) { m->hparams->rope_f0 = 1e38f; }, "RoPE angles"},
      {"RoPE base", "dvo-rope", [](dvo::fb::ModelT* m) { m->hparams->rope_base = 1e-32f; }, "RoPE angles"},
      {"normalisation", "dvo-cosine", [](dvo::fb::ModelT* m) { m->hparams->std[2] = 1e-35f; },
       "normalise pixels"},
      {"named dpt hook", "dvo_dpt-cosine", [](dvo::fb::ModelT* m) { m->hparams->dpt_hooks[3] = -1; },
       "dpt_hooks[3] = -1"},
      {"named std", "dvo-cosine", [](dvo::fb::ModelT* m) { m->hparams->std[1] = -1; }, "std[1] = -1"},
  };
  for (const Case& c : opened) {
    SCOPED_TRACE(c.what);
    EXPECT_REFUSED(edited(c.model, c.edit), DVO_ERROR_INVALID_MODEL, c.message);
  }

  // A large but representable RoPE model opens, and its arena is reported without wrapping
  // (planning allocates no arena).
  const std::vector<uint8_t> big = edited("dvo-rope", [](dvo::fb::ModelT* m) {
    m->hparams->img_height = 4096;
    m->hparams->img_width = 4096;
  });
  AlignedBytes b = aligned_copy(big.data(), big.size());
  ModelHandle model;
  ASSERT_EQ(dvo_model_open_memory(b.get(), b.size, &model.m), DVO_OK) << dvo_last_error();
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = 1;
  dvo_arena_info info;
  ASSERT_EQ(dvo_session_arena_size(model.m, &o, &info), DVO_OK) << dvo_last_error();
  const std::size_t tokens = (4096 / 16) * (4096 / 16);
  EXPECT_GE(info.arena_bytes, tokens * 16 * 16 * 3 * sizeof(float)) << "the patch matrix alone";
  EXPECT_LT(info.arena_bytes, std::size_t(1) << 40);
  EXPECT_GE(info.arena_bytes, info.lower_bound_bytes);
}

TEST(ModelHardening, EveryGoldenModelStillOpens) {
  for (const GoldenCase& c : golden().cases) EXPECT_EQ(open_bytes(read_file(c.model_path)).status, DVO_OK) << c.name;
}

// ---- frames ------------------------------------------------------------------------------------

struct Stream {
  ModelHandle model;
  SessionHandle session;
  dvo_model_info info{};
  explicit Stream(const GoldenCase& c, int threads = 2, int input_w = 0, int input_h = 0) {
    EXPECT_EQ(dvo_model_open_file(c.model_path.c_str(), &model.m), DVO_OK) << dvo_last_error();
    dvo_model_get_info(model.m, &info);
    dvo_session_options o = dvo_session_default_options();
    o.num_threads = threads;
    o.input_width = input_w;
    o.input_height = input_h;
    EXPECT_EQ(dvo_session_create(model.m, &o, &session.s), DVO_OK) << dvo_last_error();
  }
  dvo_status push(const dvo_image& img, FrameOutput* out) {
    dvo_frame_result r;
    const dvo_status s = dvo_session_push_frame(session.s, &img, &r);
    if (s == DVO_OK && out) *out = capture_output(r);
    return s;
  }
};

void expect_finite(const FrameOutput& o, const dvo_model_info& info, const std::string& what) {
  std::size_t bad = 0, out_of_range = 0;
  for (float d : o.depth) {
    if (!std::isfinite(d)) ++bad;
    else if (d < info.min_depth || d > info.max_depth) ++out_of_range;
  }
  EXPECT_EQ(bad, 0u) << what << ": non-finite depth values";
  EXPECT_EQ(out_of_range, 0u) << what << ": depth outside [min_depth, max_depth]";
  for (float v : o.pose6) EXPECT_TRUE(std::isfinite(v)) << what;
  for (float v : o.pose) EXPECT_TRUE(std::isfinite(v)) << what;
  EXPECT_EQ(o.pose[15], 1.0f) << what;
}

class EveryGoldenCase : public ::testing::TestWithParam<std::size_t> {};

TEST_P(EveryGoldenCase, FiniteOutputsForHostileImages) {
  const GoldenCase& c = golden().cases[GetParam()];
  const int w = golden().width, h = golden().height;
  Stream s(c);
  // Every transition between the patterns, each pattern after itself included: a de Bruijn
  // sequence B(4, 2), the 16 ordered pairs in 17 frames (checked below, so it stays true).
  const Pattern Z = Pattern::kZero, F = Pattern::kFull, N = Pattern::kNoise, C = Pattern::kChecker;
  const Pattern seq[] = {Z, Z, F, Z, N, Z, C, F, F, N, F, C, N, N, C, C, Z};
  bool pair_seen[4][4] = {};
  for (std::size_t i = 1; i < sizeof(seq) / sizeof(seq[0]); ++i)
    pair_seen[static_cast<int>(seq[i - 1])][static_cast<int>(seq[i])] = true;
  for (int a = 0; a < 4; ++a)
    for (int b = 0; b < 4; ++b)
      ASSERT_TRUE(pair_seen[a][b]) << pattern_name(Pattern(a)) << " -> " << pattern_name(Pattern(b));
  uint32_t seed = 7;
  for (Pattern p : seq) {
    const std::vector<uint8_t> img = make_image(p, w, h, seed++);
    FrameOutput o;
    ASSERT_EQ(s.push(image_of(img, w, h), &o), DVO_OK) << dvo_last_error();
    expect_finite(o, s.info, std::string(pattern_name(p)) + " on " + c.name);
  }
  // A real frame after the hostile ones, and the real frame against each pattern.
  for (Pattern p : {Pattern::kZero, Pattern::kFull, Pattern::kChecker}) {
    const std::vector<uint8_t> img = make_image(p, w, h);
    FrameOutput o;
    ASSERT_EQ(s.push(image_of(golden().frames[1], w, h), &o), DVO_OK);
    expect_finite(o, s.info, "real frame on " + c.name);
    ASSERT_EQ(s.push(image_of(img, w, h), &o), DVO_OK);
    expect_finite(o, s.info, std::string(pattern_name(p)) + " after a real frame on " + c.name);
  }
}

TEST_P(EveryGoldenCase, RefusedFramesMidStreamChangeNothing) {
  const GoldenCase& c = golden().cases[GetParam()];
  const int w = golden().width, h = golden().height;
  const auto& f = golden().frames;
  Stream plain(c), offered(c);
  std::vector<FrameOutput> want(3), got(3);
  for (int i = 0; i < 3; ++i) ASSERT_EQ(plain.push(image_of(f[i], w, h), &want[i]), DVO_OK);

  // Frames of other resolutions and broken descriptors, offered between every good frame.
  const std::vector<uint8_t> big = make_image(Pattern::kNoise, 2 * w, 2 * h);
  const dvo_image refused[] = {
      {big.data(), 2 * w, 2 * h, 6 * w},  // another camera mode
      {big.data(), w + 16, h, 3 * (w + 16)},
      {big.data(), w, h - 16, 3 * w},
      {big.data(), h, w, 3 * h},          // transposed
      {big.data(), 1, 1, 3},
      {big.data(), -w, h, 3 * w},
      {big.data(), w, -h, 3 * w},
      {big.data(), std::numeric_limits<int>::max(), h, std::numeric_limits<int>::max()},
      {big.data(), w, std::numeric_limits<int>::min(), 3 * w},
      {nullptr, w, h, 3 * w},
      {big.data(), w, h, 3 * w - 1},
      {big.data(), w, h, 0},
      {big.data(), w, h, -3 * w},
      {big.data(), w, h, std::numeric_limits<int>::min()},
  };
  dvo_session_stats before, after;
  for (int i = 0; i < 3; ++i) {
    ASSERT_EQ(dvo_session_get_stats(offered.session.s, &before), DVO_OK);
    for (const dvo_image& bad : refused) {
      dvo_frame_result r;
      std::memset(&r, 0x5A, sizeof(r));
      dvo_frame_result untouched = r;
      EXPECT_EQ(dvo_session_push_frame(offered.session.s, &bad, &r), DVO_ERROR_INVALID_ARGUMENT)
          << bad.width << "x" << bad.height << " stride " << bad.stride_bytes;
      EXPECT_GT(std::strlen(dvo_last_error()), 10u);
      EXPECT_EQ(std::memcmp(&r, &untouched, sizeof(r)), 0) << "a refused frame must not write the result";
    }
    const dvo_image good = image_of(f[i], w, h);
    EXPECT_EQ(dvo_session_push_frame(offered.session.s, &good, nullptr), DVO_ERROR_INVALID_ARGUMENT);
    ASSERT_EQ(dvo_session_get_stats(offered.session.s, &after), DVO_OK);
    EXPECT_EQ(after.frames, before.frames);
    EXPECT_EQ(after.encoder_runs, before.encoder_runs);
    ASSERT_EQ(offered.push(good, &got[i]), DVO_OK);
    EXPECT_TRUE(same_bits(got[i], want[i])) << "frame " << i << " differs from the uninterrupted stream";
    EXPECT_EQ(got[i].index, uint64_t(i));
  }
}

std::string case_label(const ::testing::TestParamInfo<std::size_t>& info) {
  std::string n = golden().cases[info.param].name;
  for (char& ch : n)
    if (!std::isalnum(static_cast<unsigned char>(ch))) ch = '_';
  return n;
}
INSTANTIATE_TEST_SUITE_P(Golden, EveryGoldenCase, ::testing::Range<std::size_t>(0, golden().cases.size()), case_label);

TEST(HostileFrames, ResizedInputsOfAnySizeGiveFiniteOutputs) {
  const GoldenCase& c = golden_case("dvo_dpt_ad-rope");
  struct Size {
    int w, h;
  } sizes[] = {{1, 1}, {3, 2}, {2, 3}, {641, 479}, {4096, 1}, {1, 4096}, {113, 81}};
  for (const Size& sz : sizes) {
    const std::string what = std::to_string(sz.w) + "x" + std::to_string(sz.h);
    Stream s(c, 2, sz.w, sz.h), t(c, 2, sz.w, sz.h);
    // Padded rows with garbage in the padding, which must never be read as pixels: the same
    // frames with other padding bytes give the same bits.
    const int stride = 3 * sz.w + 5;
    for (Pattern p : {Pattern::kNoise, Pattern::kFull, Pattern::kChecker, Pattern::kZero, Pattern::kNoise}) {
      const std::vector<uint8_t> img = make_image(p, sz.w, sz.h, uint32_t(sz.w * 31 + sz.h));
      std::vector<uint8_t> a_bytes(std::size_t(stride) * sz.h, 0xEE), b_bytes(a_bytes.size(), 0x11);
      for (int y = 0; y < sz.h; ++y) {
        std::memcpy(a_bytes.data() + std::size_t(y) * stride, img.data() + std::size_t(y) * 3 * sz.w, 3 * sz.w);
        std::memcpy(b_bytes.data() + std::size_t(y) * stride, img.data() + std::size_t(y) * 3 * sz.w, 3 * sz.w);
      }
      FrameOutput a, b;
      ASSERT_EQ(s.push(dvo_image{a_bytes.data(), sz.w, sz.h, stride}, &a), DVO_OK) << dvo_last_error();
      ASSERT_EQ(t.push(dvo_image{b_bytes.data(), sz.w, sz.h, stride}, &b), DVO_OK) << dvo_last_error();
      expect_finite(a, s.info, what + " " + pattern_name(p));
      EXPECT_TRUE(same_bits(a, b)) << what << " " << pattern_name(p) << ": padding bytes changed the output";
    }
  }
}

// The fuzzers' micro models (tests/fuzz/models: 2x3, 3x2 grids, patch 4, one block each) give
// finite outputs too, at their own size and resized.
TEST(HostileFrames, MicroModelsGiveFiniteOutputs) {
  for (const char* name : {"linear-cosine", "linear-ad-rope", "dpt-ad-rope", "dpte-cosine"}) {
    SCOPED_TRACE(name);
    const std::string path = std::string(DVO_FUZZ_MODELS_DIR) + "/" + name + ".dvo";
    ModelHandle model;
    ASSERT_EQ(dvo_model_open_file(path.c_str(), &model.m), DVO_OK) << dvo_last_error();
    dvo_model_info info;
    ASSERT_EQ(dvo_model_get_info(model.m, &info), DVO_OK);
    for (int resized = 0; resized < 2; ++resized) {
      dvo_session_options o = dvo_session_default_options();
      o.num_threads = 1 + resized;
      const int w = resized ? 97 : info.width, h = resized ? 5 : info.height;
      o.input_width = resized ? w : 0;
      o.input_height = resized ? h : 0;
      SessionHandle s;
      ASSERT_EQ(dvo_session_create(model.m, &o, &s.s), DVO_OK) << dvo_last_error();
      for (Pattern p : {Pattern::kZero, Pattern::kFull, Pattern::kNoise, Pattern::kChecker, Pattern::kNoise}) {
        const std::vector<uint8_t> img = make_image(p, w, h, 3);
        const dvo_image im = image_of(img, w, h);
        dvo_frame_result r;
        ASSERT_EQ(dvo_session_push_frame(s.s, &im, &r), DVO_OK) << dvo_last_error();
        expect_finite(capture_output(r), info, pattern_name(p));
      }
    }
  }
}

TEST(HostileFrames, ResetMidStreamStartsAFreshStream) {
  for (const char* name : {"dvo-cosine", "dvo_dpt_ad-rope", "dvo-dpt_e-cosine"}) {
    SCOPED_TRACE(name);
    const GoldenCase& c = golden_case(name);
    const int w = golden().width, h = golden().height;
    const auto& f = golden().frames;
    Stream fresh(c), reused(c);
    FrameOutput want[2], got;
    ASSERT_EQ(fresh.push(image_of(f[2], w, h), &want[0]), DVO_OK);
    ASSERT_EQ(fresh.push(image_of(f[0], w, h), &want[1]), DVO_OK);

    ASSERT_EQ(dvo_session_reset(reused.session.s), DVO_OK);  // before any frame: a no-op
    ASSERT_EQ(reused.push(image_of(f[0], w, h), &got), DVO_OK);
    ASSERT_EQ(reused.push(image_of(f[1], w, h), &got), DVO_OK);
    ASSERT_EQ(dvo_session_reset(reused.session.s), DVO_OK);
    ASSERT_EQ(dvo_session_reset(reused.session.s), DVO_OK);  // twice in a row
    ASSERT_EQ(reused.push(image_of(f[2], w, h), &got), DVO_OK);
    EXPECT_TRUE(same_bits(got, want[0]));
    EXPECT_EQ(got.first, 1);
    EXPECT_EQ(got.index, 0u);
    ASSERT_EQ(reused.push(image_of(f[0], w, h), &got), DVO_OK);
    EXPECT_TRUE(same_bits(got, want[1])) << "the frame after a reset decodes against the reset's first frame only";
    EXPECT_EQ(got.index, 1u);
    // A refused frame right after a reset leaves the stream at its start.
    ASSERT_EQ(dvo_session_reset(reused.session.s), DVO_OK);
    const dvo_image bad{f[0].data(), w / 2, h, 3 * w};
    dvo_frame_result r;
    EXPECT_EQ(dvo_session_push_frame(reused.session.s, &bad, &r), DVO_ERROR_INVALID_ARGUMENT);
    ASSERT_EQ(reused.push(image_of(f[2], w, h), &got), DVO_OK);
    EXPECT_TRUE(same_bits(got, want[0]));
    dvo_session_stats st;
    ASSERT_EQ(dvo_session_get_stats(reused.session.s, &st), DVO_OK);
    EXPECT_EQ(st.frames, 5u);
    EXPECT_EQ(st.encoder_runs, 5u);
  }
}

TEST(HostileFrames, NullAndBadArgumentsEverywhere) {
  const GoldenCase& c = golden_case("dvo-cosine");
  Stream s(c);
  dvo_frame_result r;
  dvo_session_stats st;
  dvo_arena_info ai;
  dvo_model_info mi;
  EXPECT_EQ(dvo_session_push_frame(s.session.s, nullptr, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_get_stats(s.session.s, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_arena_size(s.model.m, nullptr, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_arena_size(nullptr, nullptr, &ai), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_model_get_info(s.model.m, nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_model_get_info(nullptr, &mi), DVO_ERROR_INVALID_ARGUMENT);
  dvo_model* m = reinterpret_cast<dvo_model*>(0x1);
  EXPECT_EQ(dvo_model_open_memory(nullptr, 0, &m), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(m, nullptr) << "the out handle is cleared on failure";
  alignas(64) static const uint8_t empty[64] = {};
  EXPECT_EQ(dvo_model_open_memory(empty, 0, &m), DVO_ERROR_INVALID_MODEL);
  EXPECT_EQ(dvo_model_open_memory(empty, sizeof(empty), &m), DVO_ERROR_INVALID_MODEL);
  EXPECT_EQ(dvo_model_open_memory(empty, sizeof(empty), nullptr), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_model_open_file("", &m), DVO_ERROR_IO);
  EXPECT_EQ(dvo_model_open_file("/dev/null", &m), DVO_ERROR_IO) << "not a regular file";
  EXPECT_EQ(m, nullptr);
  dvo_session* sp = reinterpret_cast<dvo_session*>(0x1);
  dvo_session_options o = dvo_session_default_options();
  o.input_width = o.input_height = 1 << 20;
  EXPECT_EQ(dvo_session_create(s.model.m, &o, &sp), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(sp, nullptr);
  o = dvo_session_default_options();
  o.num_threads = std::numeric_limits<int>::min();
  EXPECT_EQ(dvo_session_create(s.model.m, &o, &sp), DVO_ERROR_INVALID_ARGUMENT);
  o = dvo_session_default_options();
  o.pixel_format = static_cast<dvo_pixel_format>(-1);
  EXPECT_EQ(dvo_session_create(s.model.m, &o, &sp), DVO_ERROR_INVALID_ARGUMENT);
  EXPECT_EQ(dvo_session_get_stats(s.session.s, &st), DVO_OK);
  EXPECT_EQ(st.frames, 0u);
  (void)r;
  EXPECT_STREQ(dvo_status_name(static_cast<dvo_status>(99)), "DVO_STATUS_UNKNOWN");
}

// ---- threads -----------------------------------------------------------------------------------

std::vector<FrameOutput> run_stream(dvo_session* s, int frames) {
  const int w = golden().width, h = golden().height;
  const auto& f = golden().frames;
  std::vector<FrameOutput> out;
  for (int i = 0; i < frames; ++i) {
    // f0 f1 f2 f1 f0 f1 ...: revisits, so the token cache alternates halves.
    const int k = (i / 2) % 2 == 0 ? i % 3 : 2 - i % 3;
    const dvo_image img = image_of(f[std::size_t(k)], w, h);
    dvo_frame_result r;
    if (dvo_session_push_frame(s, &img, &r) != DVO_OK) {
      ADD_FAILURE() << dvo_last_error();
      return out;
    }
    out.push_back(capture_output(r));
  }
  return out;
}

TEST(Concurrency, OneModelSharedBySessionsOnFourThreads) {
  constexpr int kThreads = 4, kWorkers = 2, kFrames = 6;
  for (const char* name : {"dvo_dpt_ad-rope", "dvo-cosine", "dvo-dpt_e-cosine"}) {
    SCOPED_TRACE(name);
    ModelHandle model;
    ASSERT_EQ(dvo_model_open_file(golden_case(name).model_path.c_str(), &model.m), DVO_OK);
    dvo_session_options o = dvo_session_default_options();
    o.num_threads = kWorkers;
    std::vector<FrameOutput> alone;
    {
      SessionHandle s;
      ASSERT_EQ(dvo_session_create(model.m, &o, &s.s), DVO_OK);
      alone = run_stream(s.s, kFrames);
    }
    ASSERT_EQ(alone.size(), std::size_t(kFrames));

    std::vector<std::vector<FrameOutput>> results(kThreads);
    std::vector<dvo_arena_info> arenas(kThreads);
    std::atomic<int> ready{0};
    std::vector<std::thread> threads;
    for (int t = 0; t < kThreads; ++t) {
      threads.emplace_back([&, t] {
        // Sessions created, planned and run concurrently against the one model.
        ready.fetch_add(1);
        while (ready.load() < kThreads) std::this_thread::yield();
        dvo_model_info info;
        if (dvo_model_get_info(model.m, &info) != DVO_OK) return;
        if (dvo_session_arena_size(model.m, &o, &arenas[std::size_t(t)]) != DVO_OK) return;
        dvo_session* s = nullptr;
        if (dvo_session_create(model.m, &o, &s) != DVO_OK) return;
        results[std::size_t(t)] = run_stream(s, kFrames);
        dvo_session_destroy(s);
      });
    }
    for (auto& th : threads) th.join();
    for (int t = 0; t < kThreads; ++t) {
      ASSERT_EQ(results[std::size_t(t)].size(), std::size_t(kFrames)) << "thread " << t;
      EXPECT_EQ(arenas[std::size_t(t)].arena_bytes, arenas[0].arena_bytes);
      for (int i = 0; i < kFrames; ++i)
        EXPECT_TRUE(same_bits(results[std::size_t(t)][std::size_t(i)], alone[std::size_t(i)]))
            << "thread " << t << " frame " << i;
    }
  }
}

TEST(Concurrency, ASessionMovesBetweenThreads) {
  ModelHandle model;
  ASSERT_EQ(dvo_model_open_file(golden_case("dvo_dpt_ad-cosine").model_path.c_str(), &model.m), DVO_OK);
  SessionHandle here, moving;
  ASSERT_EQ(dvo_session_create(model.m, nullptr, &here.s), DVO_OK);
  ASSERT_EQ(dvo_session_create(model.m, nullptr, &moving.s), DVO_OK);
  const std::vector<FrameOutput> want = run_stream(here.s, 6);
  std::vector<FrameOutput> got;
  // Frames pushed by three threads in turn (joined in between: the caller orders the calls).
  for (int part = 0; part < 3; ++part) {
    std::thread t([&] {
      const int w = golden().width, h = golden().height;
      for (int i = 2 * part; i < 2 * part + 2; ++i) {
        const int k = (i / 2) % 2 == 0 ? i % 3 : 2 - i % 3;
        const dvo_image img = image_of(golden().frames[std::size_t(k)], w, h);
        dvo_frame_result r;
        if (dvo_session_push_frame(moving.s, &img, &r) == DVO_OK) got.push_back(capture_output(r));
      }
    });
    t.join();
  }
  ASSERT_EQ(got.size(), want.size());
  for (std::size_t i = 0; i < got.size(); ++i) EXPECT_TRUE(same_bits(got[i], want[i])) << "frame " << i;
}

TEST(Concurrency, ModelsOpenedAndClosedOnManyThreads) {
  const std::string path = golden_case("dvo_dpt_ad-cosine").model_path;
  const AlignedBytes bytes = read_file_aligned(path);
  std::atomic<int> failures{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 5; ++i) {
        dvo_model* m = nullptr;
        const dvo_status s = (t + i) % 2 ? dvo_model_open_file(path.c_str(), &m)
                                         : dvo_model_open_memory(bytes.get(), bytes.size, &m);
        if (s != DVO_OK) failures.fetch_add(1);
        dvo_model_close(m);
      }
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(failures.load(), 0);
}

TEST(Concurrency, LastErrorIsPerThread) {
  std::atomic<int> step{0};
  std::string other_message;
  std::thread other([&] {
    dvo_model* m = nullptr;
    dvo_model_open_file("/nonexistent/other-thread.dvo", &m);
    step.store(1);
    while (step.load() < 2) std::this_thread::yield();
    other_message = dvo_last_error();
  });
  while (step.load() < 1) std::this_thread::yield();
  dvo_session* s = nullptr;
  EXPECT_EQ(dvo_session_create(nullptr, nullptr, &s), DVO_ERROR_INVALID_ARGUMENT);
  const std::string mine = dvo_last_error();
  step.store(2);
  other.join();
  EXPECT_NE(mine.find("model is null"), std::string::npos) << mine;
  EXPECT_NE(other_message.find("other-thread.dvo"), std::string::npos) << other_message;
}

}  // namespace
}  // namespace dvo_test
