// The reference family of linear.h: fp32 weights read in place, fp16 weights widened to fp32 in
// blocks of output channels, int8 weights with the shared per-row activation quantisation and
// exact int32 accumulation. These define the results every SIMD family must reproduce.
#include <algorithm>
#include <cmath>
#include <cstring>

#include "dvo/kernels/reference.h"
#include "internal/impl.h"

namespace dvo::kernels::detail {
namespace {

constexpr int kF16Block = 64;  // output channels widened at a time

// ---- fp32 ----------------------------------------------------------------------------------------
void f32_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void*) {
  ref::GemmArgs g;
  g.a = a;
  g.lda = lda;
  g.w = static_cast<const float*>(w.weights);
  g.ldw = w.k;
  g.bias = w.bias;
  g.c = c;
  g.ldc = ldc;
  g.n_cols = w.n;
  g.k = w.k;
  g.alpha = alpha;
  g.accumulate = accumulate;
  ref::gemm_f32(g, m_begin, m_end);
}

// ---- fp16 ----------------------------------------------------------------------------------------
std::size_t f16_scratch(const PackedLinear& w, int) { return std::size_t(kF16Block) * w.k * sizeof(float); }
void f16_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
             int m_begin, int m_end, void* scratch) {
  const uint16_t* half = static_cast<const uint16_t*>(w.weights);
  float* block = static_cast<float*>(scratch);
  for (int j0 = 0; j0 < w.n; j0 += kF16Block) {
    const int nb = std::min(kF16Block, w.n - j0);
    for (std::size_t i = 0; i < std::size_t(nb) * w.k; ++i) block[i] = half_to_float(half[std::size_t(j0) * w.k + i]);
    ref::GemmArgs g;
    g.a = a;
    g.lda = lda;
    g.w = block;
    g.ldw = w.k;
    g.bias = w.bias ? w.bias + j0 : nullptr;
    g.c = c + j0;
    g.ldc = ldc;
    g.n_cols = nb;
    g.k = w.k;
    g.alpha = alpha;
    g.accumulate = accumulate;
    ref::gemm_f32(g, m_begin, m_end);
  }
}

// ---- int8 ----------------------------------------------------------------------------------------
// Layout: q [n][k] int8, then (64-aligned) scales [n] float (kReferenceS8Layout).
std::size_t s8_scratch(const PackedLinear& w, int) { return align64(std::size_t(w.k)); }
void s8_run(const PackedLinear& w, const float* a, int lda, float* c, int ldc, float alpha, bool accumulate,
            int m_begin, int m_end, void* scratch) {
  const int8_t* q = static_cast<const int8_t*>(w.weights);
  int8_t* qa = static_cast<int8_t*>(scratch);
  for (int m = m_begin; m < m_end; ++m) {
    const float sa = quantize_row_s8(a + std::size_t(m) * lda, w.k, w.act.static_scale, qa);
    float* out = c + std::size_t(m) * ldc;
    for (int j = 0; j < w.n; ++j) {
      const int8_t* row = q + std::size_t(j) * w.k;
      int32_t acc = 0;
      for (int i = 0; i < w.k; ++i) acc += int32_t(qa[i]) * int32_t(row[i]);
      // The exact float expression every int8 family reproduces (internal/impl.h).
      float v = static_cast<float>(acc) * (sa * w.scales[j]);
      if (w.bias) v += w.bias[j];
      v *= alpha;
      out[j] = accumulate ? out[j] + v : v;
    }
  }
}

// ---- convolutions --------------------------------------------------------------------------------
void conv_f32_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  ref::Conv2dArgs a;
  a.in = io.in;
  a.in_h = io.in_h;
  a.in_w = io.in_w;
  a.in_c = w.in_c;
  a.w = static_cast<const float*>(w.weights);
  a.bias = w.bias;
  a.out_c = w.out_c;
  a.kernel = w.kernel;
  a.stride = io.stride;
  a.pad = io.pad;
  a.out = io.out;
  a.residual = io.residual;
  a.relu = io.relu;
  ref::conv2d_nhwc_f32(a, oy_begin, oy_end);
}

// One output channel's widened weights at a time.
std::size_t conv_f16_scratch(const PackedConv& w, int) {
  return std::size_t(w.kernel) * w.kernel * w.in_c * sizeof(float);
}
void conv_f16_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void* scratch) {
  const uint16_t* half = static_cast<const uint16_t*>(w.weights);
  float* wf = static_cast<float*>(scratch);
  const std::size_t per_out = std::size_t(w.kernel) * w.kernel * w.in_c;
  // Widen one output channel, convolve it into a strided view of the output: the reference conv
  // kernel with out_c = 1 writes [oy][ox][0], so run it per channel through a one-channel map.
  for (int oy = oy_begin; oy < oy_end; ++oy) {
    for (int co = 0; co < w.out_c; ++co) {
      for (std::size_t i = 0; i < per_out; ++i) wf[i] = half_to_float(half[co * per_out + i]);
      for (int ox = 0; ox < io.out_w; ++ox) {
        float acc = w.bias ? w.bias[co] : 0.0f;
        for (int ky = 0; ky < w.kernel; ++ky) {
          const int iy = oy * io.stride + ky - io.pad;
          if (iy < 0 || iy >= io.in_h) continue;
          for (int kx = 0; kx < w.kernel; ++kx) {
            const int ix = ox * io.stride + kx - io.pad;
            if (ix < 0 || ix >= io.in_w) continue;
            const float* x = io.in + (std::size_t(iy) * io.in_w + ix) * w.in_c;
            const float* k = wf + (std::size_t(ky) * w.kernel + kx) * w.in_c;
            for (int ci = 0; ci < w.in_c; ++ci) acc += x[ci] * k[ci];
          }
        }
        const std::size_t o = (std::size_t(oy) * io.out_w + ox) * w.out_c + co;
        float v = io.residual ? acc + io.residual[o] : acc;
        if (io.relu && v < 0.0f) v = 0.0f;  // torch.relu: NaN and -0 pass
        io.out[o] = v;
      }
    }
  }
}

// int8: OHWI q [out_c][kernel][kernel][in_c] with per-channel scales, on the quantised input map
// (in_c_pad = in_c for this family); the exact int32 sum over the valid taps, then the float
// expression of linear.h's ConvIo.
void conv_s8_run(const PackedConv& w, const ConvIo& io, int oy_begin, int oy_end, void*) {
  const int8_t* q = static_cast<const int8_t*>(w.weights);
  const int k = w.kernel, cin = w.in_c_pad;
  for (int oy = oy_begin; oy < oy_end; ++oy) {
    for (int ox = 0; ox < io.out_w; ++ox) {
      for (int co = 0; co < w.out_c; ++co) {
        int32_t acc = 0;
        for (int ky = 0; ky < k; ++ky) {
          const int iy = oy * io.stride + ky - io.pad;
          if (iy < 0 || iy >= io.in_h) continue;
          for (int kx = 0; kx < k; ++kx) {
            const int ix = ox * io.stride + kx - io.pad;
            if (ix < 0 || ix >= io.in_w) continue;
            const int8_t* x = io.in_q + (std::size_t(iy) * io.in_w + ix) * cin;
            const int8_t* wt = q + ((std::size_t(co) * k + ky) * k + kx) * w.in_c;
            for (int ci = 0; ci < w.in_c; ++ci) acc += int32_t(x[ci]) * int32_t(wt[ci]);
          }
        }
        const std::size_t o = (std::size_t(oy) * io.out_w + ox) * w.out_c + co;
        float v = static_cast<float>(acc) * (io.in_scale * w.scales[co]);
        if (w.bias) v += w.bias[co];
        if (io.residual) v += io.residual[o];
        if (io.relu && v < 0.0f) v = 0.0f;  // torch.relu: NaN and -0 pass
        io.out[o] = v;
      }
    }
  }
}

}  // namespace

extern const LinearImpl kReferenceLinear[kNumWeightTypes] = {
    {no_linear_scratch, f32_run}, {f16_scratch, f16_run}, {s8_scratch, s8_run}};
extern const ConvImpl kReferenceConvF32{no_conv_scratch, conv_f32_run};
extern const ConvImpl kReferenceConvF16{conv_f16_scratch, conv_f16_run};
extern const ConvImpl kReferenceConvS8{no_conv_scratch, conv_s8_run};

}  // namespace dvo::kernels::detail
