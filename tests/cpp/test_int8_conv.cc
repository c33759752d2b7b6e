// int8 convolutions (linear.h, ConvIo): every family with int8 conv kernels of its own, and the
// reference family itself, against a naive implementation written here from the definition:
//   v = float(exact int32 sum over the valid taps) * (in_scale * scale[co]); + bias; + residual; relu
// on random odd-sized maps (channels not a multiple of any kernel's group, borders, strides 1 and
// 2, kernels 1 and 3, padding 0 and 1), signed and ReLU'd (non-negative) inputs: bit-identical.
// Plus the input quantisation (quantize_conv_input) against the Linear's per-row rule applied to
// the whole map, and row splits giving the same bits. docs/KERNELS.md ("Kernel families").
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "dvo/kernels/linear.h"
#include "dvo/kernels/reference.h"
#include "dvo/kernels/cpu.h"
#include "internal/impl.h"

#if defined(__x86_64__)
namespace dvo::kernels::detail {
void x86_vnni_s8_force_path(int path);  // vnni_s8.cc: 0 auto, 1 zmm, 2 ymm (AVX-VNNI)
}
#endif

namespace {

namespace dk = dvo::kernels;
using dk::Family;
using dk::WeightType;

struct Aligned {
  std::unique_ptr<uint8_t, void (*)(void*)> p{nullptr, std::free};
  explicit Aligned(std::size_t n) : p(static_cast<uint8_t*>(std::aligned_alloc(64, (n + 64) / 64 * 64)), std::free) {
    std::memset(p.get(), 0xCD, (n + 64) / 64 * 64);  // garbage: kernels must not depend on it
  }
  uint8_t* get() const { return p.get(); }
};

struct Case {
  int in_h, in_w, in_c, out_c, kernel, stride, pad;
  bool bias, residual, relu, nonneg_input;
  unsigned seed;
};

std::string describe(const Case& c) {
  char b[160];
  std::snprintf(b, sizeof(b), "%dx%dx%d -> %d, k%d s%d p%d bias %d res %d relu %d nonneg %d", c.in_h, c.in_w, c.in_c,
                c.out_c, c.kernel, c.stride, c.pad, int(c.bias), int(c.residual), int(c.relu), int(c.nonneg_input));
  return b;
}

struct Data {
  Case c;
  int out_h = 0, out_w = 0;
  std::vector<float> in, bias, residual, scales;
  std::vector<int8_t> w;  // OHWI
};

Data make(const Case& c) {
  Data d;
  d.c = c;
  d.out_h = dk::ref::conv2d_out_size(c.in_h, c.kernel, c.stride, c.pad);
  d.out_w = dk::ref::conv2d_out_size(c.in_w, c.kernel, c.stride, c.pad);
  std::mt19937 rng(c.seed);
  std::normal_distribution<float> nd(0.0f, 1.0f);
  std::uniform_int_distribution<int> qd(-127, 127);
  d.in.resize(std::size_t(c.in_h) * c.in_w * c.in_c);
  for (float& x : d.in) x = nd(rng) + 0.01f;
  d.w.resize(std::size_t(c.out_c) * c.kernel * c.kernel * c.in_c);
  for (int8_t& x : d.w) x = static_cast<int8_t>(qd(rng));
  d.w[0] = 127;
  d.w.back() = -127;
  d.scales.resize(c.out_c);
  for (float& x : d.scales) x = 0.002f * std::exp(0.5f * nd(rng));
  if (c.bias) {
    d.bias.resize(c.out_c);
    for (float& x : d.bias) x = nd(rng);
  }
  if (c.residual) {
    d.residual.resize(std::size_t(d.out_h) * d.out_w * c.out_c);
    for (float& x : d.residual) x = nd(rng);
  }
  return d;
}

// The quantised input for a layer that reads in_c_pad channels per pixel.
struct Input {
  std::vector<int8_t> q;
  float scale = 0, inv = 1;
};

Input quantise(const Data& d, int in_c_pad) {
  const std::size_t pixels = std::size_t(d.c.in_h) * d.c.in_w;
  const dk::InputScale s = dk::dynamic_input_scale(dk::conv_input_absmax(d.in.data(), 0, d.in.size(), d.c.nonneg_input));
  Input in;
  in.scale = s.scale;
  in.inv = s.inv;
  in.q.assign(pixels * in_c_pad, 99);  // the padding must be overwritten with zeros
  dk::quantize_conv_input(d.in.data(), 0, pixels, d.c.in_c, in_c_pad, s.inv, d.c.nonneg_input, in.q.data());
  return in;
}

// The definition, independent of every kernel: explicit bounds checks, int64 sums.
std::vector<float> naive(const Data& d, const Input& in, int in_c_pad) {
  const Case& c = d.c;
  std::vector<float> out(std::size_t(d.out_h) * d.out_w * c.out_c);
  for (int oy = 0; oy < d.out_h; ++oy)
    for (int ox = 0; ox < d.out_w; ++ox)
      for (int co = 0; co < c.out_c; ++co) {
        int64_t acc = 0;
        for (int ky = 0; ky < c.kernel; ++ky)
          for (int kx = 0; kx < c.kernel; ++kx) {
            const int iy = oy * c.stride - c.pad + ky, ix = ox * c.stride - c.pad + kx;
            if (iy < 0 || iy >= c.in_h || ix < 0 || ix >= c.in_w) continue;
            for (int ci = 0; ci < c.in_c; ++ci)
              acc += int64_t(in.q[(std::size_t(iy) * c.in_w + ix) * in_c_pad + ci]) *
                     d.w[((std::size_t(co) * c.kernel + ky) * c.kernel + kx) * c.in_c + ci];
          }
        const std::size_t o = (std::size_t(oy) * d.out_w + ox) * c.out_c + co;
        float v = static_cast<float>(static_cast<int32_t>(acc)) * (in.scale * d.scales[co]);
        if (c.bias) v += d.bias[co];
        if (c.residual) v += d.residual[o];
        if (c.relu && v < 0.0f) v = 0.0f;
        out[o] = v;
      }
  return out;
}

struct Packed {
  std::unique_ptr<Aligned> mem;
  dk::PackedConv w;
};

Packed pack(Family f, const Data& d) {
  Packed p;
  p.mem = std::make_unique<Aligned>(dk::packed_conv_bytes(f, WeightType::kS8, d.c.out_c, d.c.kernel, d.c.in_c));
  dk::pack_conv(f, WeightType::kS8, d.w.data(), d.scales.data(), d.c.bias ? d.bias.data() : nullptr, d.c.out_c,
                d.c.kernel, d.c.in_c, p.mem->get(), &p.w);
  return p;
}

// Output rows [b, e) of the layer into a copy of `out`.
std::vector<float> run(const Packed& p, const Data& d, const Input& in, int b, int e, std::vector<float> out) {
  dk::ConvIo io;
  io.in_h = d.c.in_h;
  io.in_w = d.c.in_w;
  io.out = out.data();
  io.out_h = d.out_h;
  io.out_w = d.out_w;
  io.stride = d.c.stride;
  io.pad = d.c.pad;
  io.residual = d.c.residual ? d.residual.data() : nullptr;
  io.relu = d.c.relu;
  // The form of the input the layer reads: the quantised map, or (quantizes_input) the float map
  // and the quantisation's multiplier alone.
  io.in = d.in.data();
  io.in_q = p.w.quantizes_input ? nullptr : in.q.data();
  io.in_scale = in.scale;
  io.in_inv = in.inv;
  io.in_nonneg = d.c.nonneg_input;
  // The kernel's scratch, then a guard it must leave as it is.
  const std::size_t bytes = dk::conv_scratch_bytes(p.w, d.c.in_w);
  Aligned scratch(bytes + 64);
  std::memset(scratch.get() + bytes, 0x5A, 64);
  dk::conv2d_run(p.w, io, b, e, scratch.get());
  for (std::size_t i = bytes; i < bytes + 64; ++i)
    if (scratch.get()[i] != 0x5A) ADD_FAILURE() << "conv2d_run wrote past conv_scratch_bytes";
  return out;
}

bool same_bits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

std::vector<Case> cases() {
  std::vector<Case> v;
  unsigned seed = 1;
  for (int kernel : {1, 3})
    for (int stride : {1, 2})
      for (int pad : {0, 1})
        for (int in_c : {1, 5, 16, 19})
          for (int out_c : {1, 7, 16, 33}) {
            const bool flags = (seed % 3) == 0;
            v.push_back({5 + int(seed % 4), 6 + int(seed % 5), in_c, out_c, kernel, stride, pad, seed % 2 == 0, flags,
                         seed % 4 < 2, seed % 5 < 2, seed});
            ++seed;
          }
  // DPT-like: wide channels, a long row, every flag.
  v.push_back({9, 41, 64, 40, 3, 1, 1, true, true, true, true, 901});
  v.push_back({11, 13, 96, 24, 3, 2, 1, true, false, false, false, 902});
  return v;
}

// A family to test, and for x86_vnni the code path (vnni_s8.cc's test hook: 1 zmm, 2 ymm), so the
// AVX-VNNI tile is tested wherever the CPU has AVX-VNNI, AVX-512 or not.
struct Variant {
  Family family;
  int path;
  std::string name;
};

// Every family that packs int8 convolutions of its own and runs here, and the reference.
std::vector<Variant> families() {
  std::vector<Variant> v;
  for (Family x : dk::kAllFamilies) {
    if (!dk::family_runs_here(x) || !(x == Family::kReference || dk::family_has_conv(x, WeightType::kS8))) continue;
    const std::string name = dk::family_name(x);
#if defined(__x86_64__)
    if (x == Family::kX86Vnni) {
      const dk::CpuFeatures& f = dk::cpu_features();
      if (f.avx512f && f.avx512bw && f.avx512vl && f.avx512vnni) v.push_back({x, 1, name + "/zmm"});
      if (f.avxvnni) v.push_back({x, 2, name + "/ymm"});
      continue;
    }
#endif
    v.push_back({x, 0, name});
  }
  return v;
}

// Sets the variant's code path for its lifetime.
struct UsePath {
  explicit UsePath(const Variant& v) { set(v.path); }
  ~UsePath() { set(0); }
  static void set(int path) {
#if defined(__x86_64__)
    dk::detail::x86_vnni_s8_force_path(path);
#else
    (void)path;
#endif
  }
};

TEST(Int8Conv, EveryFamilyEqualsTheDefinition) {
  const std::vector<Variant> fams = families();
  ASSERT_FALSE(fams.empty());
  for (const Case& c : cases()) {
    const Data d = make(c);
    for (const Variant& v : fams) {
      const UsePath path(v);
      const Packed p = pack(v.family, d);
      ASSERT_EQ(p.w.type, WeightType::kS8);
      ASSERT_GE(p.w.in_c_pad, c.in_c);
      const Input in = quantise(d, p.w.in_c_pad);
      const std::vector<float> want = naive(d, in, p.w.in_c_pad);
      const std::vector<float> got = run(p, d, in, 0, d.out_h, std::vector<float>(want.size(), 7.0f));
      ASSERT_TRUE(same_bits(got, want)) << v.name << " " << describe(c);
    }
  }
}

TEST(Int8Conv, RowSplitsGiveTheSameBits) {
  for (const Variant& v : families()) {
    const UsePath path(v);
    const Family f = v.family;
    const Case c{13, 17, 19, 21, 3, 1, 1, true, true, true, false, 77};
    const Data d = make(c);
    const Packed p = pack(f, d);
    const Input in = quantise(d, p.w.in_c_pad);
    const std::vector<float> sentinel(std::size_t(13) * 17 * 21, 5.0f);
    const std::vector<float> whole = run(p, d, in, 0, 13, sentinel);
    for (int step : {1, 2, 5}) {
      std::vector<float> out = sentinel;
      for (int b = 0; b < 13; b += step) out = run(p, d, in, b, std::min(13, b + step), out);
      ASSERT_TRUE(same_bits(out, whole)) << v.name << " step " << step;
    }
    // A sub-range writes only its own rows.
    const std::vector<float> part = run(p, d, in, 4, 9, sentinel);
    for (std::size_t i = 0; i < part.size(); ++i) {
      const std::size_t row = i / (17 * 21);
      ASSERT_EQ(part[i], row >= 4 && row < 9 ? whole[i] : 5.0f) << v.name << " at " << i;
    }
  }
}

// The map's quantisation is the Linear's rule applied to the whole map as one row.
TEST(Int8Conv, InputQuantisationIsTheRowRuleOverTheMap) {
  std::mt19937 rng(5);
  std::normal_distribution<float> nd(0.0f, 3.0f);
  for (bool relu : {false, true}) {
    std::vector<float> x(7 * 11 * 13);
    for (float& v : x) v = nd(rng);
    std::vector<float> row = x;
    if (relu)
      for (float& v : row) v = std::fmax(v, 0.0f);
    std::vector<int8_t> want(x.size());
    const float want_scale = dk::detail::quantize_row_s8(row.data(), int(row.size()), 0.0f, want.data());
    // The max over the map in two halves, as two threads would.
    const float amax = std::fmax(dk::conv_input_absmax(x.data(), 0, 400, relu),
                                 dk::conv_input_absmax(x.data(), 400, x.size(), relu));
    const dk::InputScale s = dk::dynamic_input_scale(amax);
    EXPECT_EQ(s.scale, want_scale);
    std::vector<int8_t> got(7 * 11 * 16, 99);
    dk::quantize_conv_input(x.data(), 0, 30, 13, 16, s.inv, relu, got.data());
    dk::quantize_conv_input(x.data(), 30, 77, 13, 16, s.inv, relu, got.data());
    for (int p = 0; p < 77; ++p) {
      for (int c = 0; c < 13; ++c) ASSERT_EQ(got[p * 16 + c], want[p * 13 + c]) << "pixel " << p << " channel " << c;
      for (int c = 13; c < 16; ++c) ASSERT_EQ(got[p * 16 + c], 0) << "padding";
      if (relu) {
        for (int c = 0; c < 13; ++c) ASSERT_GE(got[p * 16 + c], 0);
      }
    }
  }
  // An all-zero map: scale 1, every q 0.
  EXPECT_EQ(dk::dynamic_input_scale(0.0f).scale, 1.0f);
}

// The float families' fused ReLU is torch.relu: NaN and -0 pass, negatives become +0.
TEST(Int8Conv, FusedReluOfTheFloatFamiliesIsTorchRelu) {
  for (Family f : dk::kAllFamilies) {
    if (!dk::family_runs_here(f)) continue;
    for (WeightType t : {WeightType::kF32}) {
      const int in_c = 3, out_c = 17;
      std::vector<float> w(std::size_t(out_c) * in_c, 0.0f), bias(out_c);
      for (int co = 0; co < out_c; ++co) bias[co] = co % 3 == 0 ? -1.5f : co % 3 == 1 ? 2.0f : -0.0f;
      bias[4] = std::nanf("");
      Aligned mem(dk::packed_conv_bytes(f, t, out_c, 1, in_c));
      dk::PackedConv p;
      dk::pack_conv(f, t, w.data(), nullptr, bias.data(), out_c, 1, in_c, mem.get(), &p);
      std::vector<float> in(2 * 3 * in_c, 1.0f), out(2 * 3 * out_c, 9.0f);
      dk::ConvIo io;
      io.in = in.data();
      io.in_h = 2;
      io.in_w = 3;
      io.out = out.data();
      io.out_h = 2;
      io.out_w = 3;
      io.relu = true;
      Aligned scratch(dk::conv_scratch_bytes(p, 3) + 64);
      dk::conv2d_run(p, io, 0, 2, scratch.get());
      for (int px = 0; px < 6; ++px)
        for (int co = 0; co < out_c; ++co) {
          const float v = out[std::size_t(px) * out_c + co], b = bias[co];
          if (std::isnan(b)) {
            EXPECT_TRUE(std::isnan(v)) << dk::family_name(f);
          } else {
            const float pre = 0.0f + b;  // the zero weights' sum, then the bias
            const float want = pre < 0.0f ? 0.0f : pre;
            EXPECT_EQ(std::memcmp(&v, &want, 4), 0) << dk::family_name(f) << " channel " << co << ": " << v;
          }
        }
    }
  }
}

}  // namespace
