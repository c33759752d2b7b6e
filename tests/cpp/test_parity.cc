// The fp32 runtime against the PyTorch reference: every paper variant, both positional
// embeddings, on synthetic (textured, non-constant) frames; golden outputs written by
// tests/golden/make_golden.py from models/crocodvo.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "test_util.h"

namespace dvo_test {
namespace {

constexpr double kParityBudget = 1e-4;  // relative L2, the foundation's budget

class Parity : public ::testing::TestWithParam<std::size_t> {};

void expect_stream_matches(const GoldenCase& c, int threads, bool from_memory) {
  const GoldenSet& g = golden();
  ModelHandle model;
  AlignedBytes bytes;
  if (from_memory) {
    bytes = read_file_aligned(c.model_path);
    ASSERT_EQ(dvo_model_open_memory(bytes.get(), bytes.size, &model.m), DVO_OK) << dvo_last_error();
  } else {
    ASSERT_EQ(dvo_model_open_file(c.model_path.c_str(), &model.m), DVO_OK) << dvo_last_error();
  }
  dvo_session_options o = dvo_session_default_options();
  o.num_threads = threads;
  o.pose_symmetric = 0;  // the paper's head: what the golden files hold
  SessionHandle session;
  ASSERT_EQ(dvo_session_create(model.m, &o, &session.s), DVO_OK) << dvo_last_error();

  const int frames = static_cast<int>(g.frames.size());
  const std::vector<FrameExpect> expected = load_expected(c, frames);
  for (int i = 0; i < frames; ++i) {
    const dvo_image img = image_of(g.frames[i], g.width, g.height);
    dvo_frame_result r;
    ASSERT_EQ(dvo_session_push_frame(session.s, &img, &r), DVO_OK) << dvo_last_error();
    ASSERT_EQ(r.depth_width * r.depth_height, c.depth_floats);
    ASSERT_EQ(r.is_first_frame, i == 0 ? 1 : 0);
    const double depth_err = rel_l2(r.depth, expected[i].depth.data(), expected[i].depth.size());
    EXPECT_LE(depth_err, kParityBudget) << c.name << " frame " << i << " depth";
    const double pose_err = i == 0 ? 0.0 : rel_l2(r.pose6, expected[i].pose6, 6);
    std::printf("parity %-20s threads %d frame %d: depth rel L2 %.2e, pose6 rel L2 %.2e\n", c.name.c_str(), threads, i,
                depth_err, pose_err);
    for (std::size_t p = 0; p < expected[i].depth.size(); ++p)
      ASSERT_TRUE(std::isfinite(r.depth[p])) << c.name << " frame " << i << " pixel " << p;
    if (i == 0) {
      // The first frame has no previous one: identity by contract, on both sides.
      for (int k = 0; k < 6; ++k) EXPECT_EQ(r.pose6[k], 0.0f);
      for (int k = 0; k < 16; ++k) EXPECT_EQ(r.pose[k], (k % 5 == 0) ? 1.0f : 0.0f);
    } else {
      EXPECT_LE(rel_l2(r.pose6, expected[i].pose6, 6), kParityBudget) << c.name << " frame " << i << " pose6";
      EXPECT_LE(rel_l2(r.pose, expected[i].pose, 16), kParityBudget) << c.name << " frame " << i << " pose";
    }
  }
}

TEST_P(Parity, StreamMatchesPyTorchTwoThreads) { expect_stream_matches(golden().cases[GetParam()], 2, false); }

TEST_P(Parity, StreamMatchesPyTorchOneThreadFromMemory) {
  expect_stream_matches(golden().cases[GetParam()], 1, true);
}

std::string case_name(const ::testing::TestParamInfo<std::size_t>& info) {
  std::string n = golden().cases[info.param].name;
  for (char& ch : n)
    if (!std::isalnum(static_cast<unsigned char>(ch))) ch = '_';
  return n;
}

INSTANTIATE_TEST_SUITE_P(Golden, Parity, ::testing::Range<std::size_t>(0, golden().cases.size()), case_name);

TEST(Golden, CoversEveryVariantWithBothEmbeddings) {
  const char* variants[] = {"dvo", "dvo+ad", "dvo+dpt", "dvo+dpt+ad", "dvo-dpt(e)"};
  for (const char* v : variants) {
    bool cosine = false, rope = false;
    for (const GoldenCase& c : golden().cases) {
      if (c.variant != v) continue;
      cosine |= c.pos_embed == "cosine";
      rope |= c.pos_embed.rfind("RoPE", 0) == 0;
    }
    EXPECT_TRUE(cosine && rope) << v;
  }
}

}  // namespace
}  // namespace dvo_test
