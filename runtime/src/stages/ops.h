// The runtime's op vocabulary: each wrapper declares one op on the ExecContext (the buffers it
// touches) and, when running, splits the reference kernel's output rows across the pool.
// Stages (encoder, decoder, heads) are written in these terms only.
#pragma once

#include <algorithm>
#include <cmath>

#include "dvo/kernels/linear.h"
#include "dvo/kernels/reference.h"
#include "exec_context.h"
#include "weights.h"

namespace dvo::ops {

namespace k = dvo::kernels::ref;

// A row-major matrix inside a buffer: `rows` x `cols`, rows `ld` floats apart, starting `col0`
// floats into each row (q, k and v are column slices of one qkv buffer).
struct Mat {
  Buffer buf;
  int rows = 0, cols = 0, ld = 0, col0 = 0;
  Mat columns(int first, int count) const { return Mat{buf, rows, count, ld, col0 + first}; }
};

// An NHWC feature map filling its buffer.
struct Map {
  Buffer buf;
  int h = 0, w = 0, c = 0;
  std::size_t floats() const { return std::size_t(h) * w * c; }
};

inline Mat new_mat(ExecContext& ctx, int rows, int cols, const char* name) {
  return Mat{ctx.scratch(std::size_t(rows) * cols, name), rows, cols, cols, 0};
}
inline Map new_map(ExecContext& ctx, int h, int w, int c, const char* name) {
  return Map{ctx.scratch(std::size_t(h) * w * c, name), h, w, c};
}
inline float* ptr(const ExecContext& ctx, const Mat& m) { return ctx.f32(m.buf) + m.col0; }
inline Mat as_mat(const Map& m) { return Mat{m.buf, m.h * m.w, m.c, m.c, 0}; }
inline Map as_map(const Mat& m, int h, int w) { return Map{m.buf, h, w, m.cols}; }

// Rows per task: enough work per task to amortise scheduling, few enough to balance 2+ threads.
inline int row_grain(int cols_work) { return std::max(1, 16384 / std::max(1, cols_work)); }

// out = alpha * (in W^T + b) (+ out when accumulate), through the layer's kernel family, in
// blocks of kRowBlock rows so the per-thread kernel scratch is sized once.
inline void linear_rows(const ExecContext& ctx, const LinearW& l, const float* a, int lda, float* c, int ldc,
                        float alpha, bool accumulate, int begin, int end, int thread) {
  void* scratch = ctx.kernel_scratch(thread);
  for (int m = begin; m < end; m += kRowBlock)
    kernels::linear_run(l.packed, a, lda, c, ldc, alpha, accumulate, m, std::min(end, m + kRowBlock), scratch);
}

inline void linear(ExecContext& ctx, const LinearW& l, const Mat& in, const Mat& out, float alpha = 1.0f,
                   bool accumulate = false) {
  ctx.op({in.buf, out.buf}, [&] {
    const float* a = ptr(ctx, in);
    float* c = ptr(ctx, out);
    ctx.pool().parallel_for(in.rows, row_grain(l.out * l.in / 64), [&](int b, int e, int t) {
      linear_rows(ctx, l, a, in.ld, c, out.ld, alpha, accumulate, b, e, t);
    });
  });
}

inline void layer_norm(ExecContext& ctx, const NormW& n, float eps, const Mat& in, const Mat& out) {
  ctx.op({in.buf, out.buf}, [&] {
    const float* x = ptr(ctx, in);
    float* y = ptr(ctx, out);
    ctx.pool().parallel_for(in.rows, row_grain(n.dim), [&](int b, int e, int) {
      ctx.float_ops().layer_norm(x, in.ld, n.gamma, n.beta, eps, y, out.ld, n.dim, b, e);
    });
  });
}

// Element-wise on whole rows of a matrix (fn(float* row, int cols)).
template <typename F>
inline void rows_inplace(ExecContext& ctx, const Mat& m, F fn) {
  ctx.op({m.buf}, [&] {
    float* base = ptr(ctx, m);
    ctx.pool().parallel_for(m.rows, row_grain(m.cols), [&](int b, int e, int) {
      for (int r = b; r < e; ++r) fn(base + std::size_t(r) * m.ld, m.cols);
    });
  });
}

inline void gelu(ExecContext& ctx, const Mat& m) {
  const auto fn = ctx.float_ops().gelu;
  rows_inplace(ctx, m, [fn](float* row, int n) { fn(row, std::size_t(n)); });
}
inline void relu(ExecContext& ctx, const Mat& m) {
  rows_inplace(ctx, m, [](float* row, int n) { k::relu_f32(row, std::size_t(n)); });
}

// dst += src where src is a constant [rows][cols] table (cosine positional embeddings).
inline void add_table(ExecContext& ctx, const float* table, const Mat& dst) {
  ctx.op({dst.buf}, [&] {
    float* d = ptr(ctx, dst);
    for (int r = 0; r < dst.rows; ++r)
      k::add_f32(table + std::size_t(r) * dst.cols, d + std::size_t(r) * dst.ld, std::size_t(dst.cols));
  });
}

// dst += src (same shapes)
inline void add(ExecContext& ctx, const Mat& src, const Mat& dst) {
  ctx.op({src.buf, dst.buf}, [&] {
    const float* s = ptr(ctx, src);
    float* d = ptr(ctx, dst);
    for (int r = 0; r < dst.rows; ++r)
      k::add_f32(s + std::size_t(r) * src.ld, d + std::size_t(r) * dst.ld, std::size_t(dst.cols));
  });
}

inline void copy(ExecContext& ctx, const Mat& src, const Mat& dst) {
  ctx.op({src.buf, dst.buf}, [&] {
    const float* s = ptr(ctx, src);
    float* d = ptr(ctx, dst);
    for (int r = 0; r < dst.rows; ++r)
      std::copy(s + std::size_t(r) * src.ld, s + std::size_t(r) * src.ld + dst.cols, d + std::size_t(r) * dst.ld);
  });
}

inline void relu_copy(ExecContext& ctx, const Map& src, const Map& dst) {
  ctx.op({src.buf, dst.buf}, [&] { k::relu_copy_f32(ctx.f32(src.buf), ctx.f32(dst.buf), src.floats()); });
}

struct RopeTables {
  Buffer pos_y, pos_x;  // int32 [N]
  Buffer cos, sin;      // [max_pos][head_dim / 4]
  int head_dim = 0;
};

inline void rope(ExecContext& ctx, const RopeTables& t, int heads, const Mat& x) {
  ctx.op({x.buf, t.pos_y, t.pos_x, t.cos, t.sin}, [&] {
    k::Rope2dArgs a;
    a.x = ptr(ctx, x);
    a.ld = x.ld;
    a.heads = heads;
    a.head_dim = t.head_dim;
    a.pos_y = ctx.as<int32_t>(t.pos_y);
    a.pos_x = ctx.as<int32_t>(t.pos_x);
    a.cos_table = ctx.f32(t.cos);
    a.sin_table = ctx.f32(t.sin);
    ctx.pool().parallel_for(x.rows, row_grain(x.cols), [&](int b, int e, int) { k::rope2d_f32(a, b, e); });
  });
}

// Scratch floats per thread that ops::attention needs for n_keys keys of head_dim channels.
inline std::size_t attention_scratch_floats(const ExecContext& ctx, int n_keys, int head_dim) {
  return ctx.float_ops().attention_scratch_floats(n_keys, head_dim);
}

// Multi-head softmax attention; `scores` holds num_threads slices of attention_scratch_floats.
// Work items are (head, query range): whole heads when there are enough of them to keep every
// thread busy (heads >= 2 x threads: a family's per-item setup, such as transposing the head's
// keys, is then paid once per head), else each head split into ceil(4 x threads / heads) ranges.
// Every family computes a row from its own query only, so the split never changes the bits.
inline void attention(ExecContext& ctx, const Mat& q, const Mat& kmat, const Mat& v, const Mat& out,
                      int heads, Buffer scores) {
  ctx.op({q.buf, kmat.buf, v.buf, out.buf, scores}, [&] {
    const int head_dim = q.cols / heads;
    k::AttentionArgs a;
    a.q = ptr(ctx, q);
    a.ldq = q.ld;
    a.k = ptr(ctx, kmat);
    a.ldk = kmat.ld;
    a.v = ptr(ctx, v);
    a.ldv = v.ld;
    a.out = ptr(ctx, out);
    a.ldo = out.ld;
    a.n_keys = kmat.rows;
    a.head_dim = head_dim;
    a.scale = 1.0f / std::sqrt(static_cast<float>(head_dim));
    const int threads = ctx.pool().size();
    const int ranges = heads >= 2 * threads ? 1 : std::max(1, std::min(q.rows, (4 * threads + heads - 1) / heads));
    const int rows_per_range = (q.rows + ranges - 1) / ranges;
    const std::size_t stride = attention_scratch_floats(ctx, a.n_keys, head_dim);
    const auto run = ctx.float_ops().attention;
    float* scratch = ctx.f32(scores);
    ctx.pool().parallel_for(heads * ranges, 1, [&](int b, int e, int thread) {
      for (int item = b; item < e; ++item) {
        const int head = item / ranges, q0 = (item % ranges) * rows_per_range;
        if (q0 < q.rows) run(a, head, q0, std::min(q.rows, q0 + rows_per_range), scratch + std::size_t(thread) * stride);
      }
    });
  });
}

// What a convolution fuses around its kernel (all exact: the same bits as the separate ops).
struct ConvFusion {
  bool relu_in = false;   // the kernel reads relu(in): int8 layers fold it into the input's
                          // quantisation; float layers need the input already ReLU'd (the caller's)
  bool relu_out = false;  // relu(v) last in the epilogue
};

// The threads' partial maxima of an int8 convolution's input map (one reduction per layer).
constexpr int kMaxPoolThreads = 64;

// max |x| (of relu(x) with relu) over a whole map, split over the threads.
inline float map_absmax(const ExecContext& ctx, const Map& m, const float* x, bool relu) {
  ThreadPool& pool = ctx.pool();
  const auto absmax = ctx.float_ops().input_absmax;
  float partial[kMaxPoolThreads] = {};
  const std::size_t n = m.floats(), threads = std::size_t(pool.size());
  pool.parallel_for(pool.size(), 1, [&](int b, int e, int) {
    for (int t = b; t < e; ++t) partial[t] = absmax(x, n * t / threads, n * (t + 1) / threads, relu);
  });
  float amax = 0.0f;
  for (std::size_t t = 0; t < threads; ++t) amax = std::fmax(amax, partial[t]);
  return amax;
}

// NHWC k x k convolution through the layer's kernel family; residual (same shape as out) is
// added when given. An int8 layer (kS8) first takes max |x| over its input map (split over the
// threads) for the per-tensor scale, then quantises the map into a scratch map of in_c_pad channels
// (linear.h, quantize_conv_input), unless its kernel quantises its input itself
// (PackedConv::quantizes_input: x86_vnni, a few rows at a time), then the convolution, in one op.
inline void conv2d(ExecContext& ctx, const ConvW& c, const Map& in, const Map& out, int stride, int pad,
                   const Map* residual = nullptr, ConvFusion fuse = {}) {
  const Buffer res = residual ? residual->buf : in.buf;
  const bool int8 = c.packed.type == kernels::WeightType::kS8;
  const bool map_q = int8 && !c.packed.quantizes_input;
  const std::size_t pixels = std::size_t(in.h) * in.w;
  const Buffer q = map_q ? ctx.scratch((pixels * c.packed.in_c_pad + 3) / 4, "conv.input_q") : in.buf;
  ctx.op({in.buf, out.buf, res, q}, [&] {
    kernels::ConvIo io;
    io.in = ctx.f32(in.buf);
    io.in_h = in.h;
    io.in_w = in.w;
    io.out = ctx.f32(out.buf);
    io.out_h = out.h;
    io.out_w = out.w;
    io.stride = stride;
    io.pad = pad;
    io.residual = residual ? ctx.f32(residual->buf) : nullptr;
    io.relu = fuse.relu_out;
    ThreadPool& pool = ctx.pool();
    if (int8) {
      const kernels::InputScale s = c.input_scale > 0 ? kernels::InputScale{c.input_scale, 1.0f / c.input_scale}
                                                      : kernels::dynamic_input_scale(map_absmax(ctx, in, io.in, fuse.relu_in));
      if (map_q) {
        int8_t* qmap = ctx.as<int8_t>(q);
        const auto quantize = ctx.float_ops().quantize_input;
        pool.parallel_for(in.h, 1, [&](int b, int e, int) {
          quantize(io.in, std::size_t(b) * in.w, std::size_t(e) * in.w, in.c, c.packed.in_c_pad, s.inv, fuse.relu_in, qmap);
        });
        io.in_q = qmap;
      }
      io.in_scale = s.scale;
      io.in_inv = s.inv;
      io.in_nonneg = fuse.relu_in;
    }
    pool.parallel_for(out.h, 1, [&](int b, int e, int t) {
      kernels::conv2d_run(c.packed, io, b, e, ctx.kernel_scratch(t));
    });
  });
}

inline void conv_transpose2d(ExecContext& ctx, const ConvTransposeW& c, const Map& in, const Map& out) {
  ctx.op({in.buf, out.buf}, [&] {
    k::ConvTranspose2dArgs a;
    a.in = ctx.f32(in.buf);
    a.in_h = in.h;
    a.in_w = in.w;
    a.in_c = in.c;
    a.w = c.w;
    a.bias = c.b;
    a.out_c = c.out_c;
    a.kernel = c.kernel;
    a.stride = c.kernel;
    a.out = ctx.f32(out.buf);
    const auto conv_transpose = ctx.float_ops().conv_transpose;
    ctx.pool().parallel_for(out.h, 1, [&](int b, int e, int) { conv_transpose(a, b, e); });
  });
}

inline void resize_bilinear(ExecContext& ctx, const Map& in, const Map& out, bool align_corners) {
  ctx.op({in.buf, out.buf}, [&] {
    const float* src = ctx.f32(in.buf);
    float* dst = ctx.f32(out.buf);
    const auto resize = ctx.float_ops().resize_bilinear;
    ctx.pool().parallel_for(out.h, 1, [&](int b, int e, int) {
      resize(src, in.h, in.w, in.c, dst, out.h, out.w, align_corners, b, e);
    });
  });
}

// 1x1 convolution of the top-left out.h x out.w window of `in` (the crop DPT applies after
// refinenet4 on odd grids comes for free: rows of the window are strided GEMMs).
inline void conv1x1_window(ExecContext& ctx, const LinearW& l, const Map& in, const Map& out) {
  ctx.op({in.buf, out.buf}, [&] {
    const float* src = ctx.f32(in.buf);
    float* dst = ctx.f32(out.buf);
    ctx.pool().parallel_for(out.h, 1, [&](int b, int e, int t) {
      for (int y = b; y < e; ++y)
        linear_rows(ctx, l, src + std::size_t(y) * in.w * in.c, in.c, dst + std::size_t(y) * out.w * out.c, out.c,
                    1.0f, false, 0, out.w, t);
    });
  });
}

}  // namespace dvo::ops
