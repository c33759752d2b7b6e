// Portable reference kernels: the ground truth every SIMD variant is tested against.
//
// Conventions (docs/KERNELS.md):
// - Row-major float32. Token matrices are [rows, cols] with a leading dimension (ld) in elements.
// - Feature maps are NHWC without the N: [height][width][channels], channels contiguous.
// - Linear weights are [out, in] (PyTorch layout). Conv2d weights are OHWI [Cout][kh][kw][Cin].
//   ConvTranspose2d weights are [kh][kw][Cout][Cin].
// - Every kernel works on a range of output rows [begin, end) so the runtime can split it across
//   threads; a kernel never allocates, never keeps state, and writes only its own rows.
#pragma once

#include <cstddef>
#include <cstdint>

namespace dvo::kernels::ref {

// ---- GEMM -------------------------------------------------------------------------------------
// c[m][n] = alpha * (sum_k a[m][k] * w[n][k] + bias[n]) + (accumulate ? c[m][n] : 0)
// for rows m in [m_begin, m_end) and all n in [0, n_cols). bias may be null.
struct GemmArgs {
  const float* a = nullptr;
  int lda = 0;
  const float* w = nullptr;  // [n_cols][k]
  int ldw = 0;
  const float* bias = nullptr;
  float* c = nullptr;
  int ldc = 0;
  int n_cols = 0;
  int k = 0;
  float alpha = 1.0f;
  bool accumulate = false;
};
void gemm_f32(const GemmArgs& args, int m_begin, int m_end);

// ---- normalisation and element-wise ------------------------------------------------------------
// y[r] = (x[r] - mean(x[r])) / sqrt(var(x[r]) + eps) * gamma + beta, biased variance (PyTorch).
// y may alias x. gamma / beta may be null (1 / 0).
void layer_norm_f32(const float* x, int ldx, const float* gamma, const float* beta, float eps,
                    float* y, int ldy, int dim, int row_begin, int row_end);

// Exact GELU: 0.5 * x * (1 + erf(x / sqrt(2))), in place on n values.
void gelu_f32(float* x, std::size_t n);
void relu_f32(float* x, std::size_t n);
// y = relu(x), out of place.
void relu_copy_f32(const float* x, float* y, std::size_t n);
// y[i] += x[i]
void add_f32(const float* x, float* y, std::size_t n);

// ---- attention ---------------------------------------------------------------------------------
// For one head h and query rows [q_begin, q_end):
//   out[q][h*hd + j] = sum_t softmax_t(scale * <q[q][h*hd..], k[t][h*hd..]>) * v[t][h*hd + j]
// Q, K, V and out are token matrices (head h occupies columns [h*hd, (h+1)*hd)); n_keys rows of K, V.
// scratch holds n_keys floats: one row of scores at a time, never an n_q x n_keys matrix.
// out may alias q (same ld): each query row is consumed before its output row is written.
struct AttentionArgs {
  const float* q = nullptr;
  int ldq = 0;
  const float* k = nullptr;
  int ldk = 0;
  const float* v = nullptr;
  int ldv = 0;
  float* out = nullptr;
  int ldo = 0;
  int n_keys = 0;
  int head_dim = 0;
  float scale = 1.0f;
};
void attention_f32(const AttentionArgs& args, int head, int q_begin, int q_end, float* scratch);

// ---- positional embeddings ---------------------------------------------------------------------
// RoPE-2D (CroCo convention) in place on token rows [row_begin, row_end) of x (ld columns),
// `heads` heads of head_dim each. Token r sits at patch (pos_y[r], pos_x[r]). In each head the first
// head_dim/2 channels are rotated by the row index, the second half by the column index; a half of
// size d rotates pairs (i, i + d/2) by angle pos * inv_freq[i] (rotate-half convention).
// cos_table/sin_table are [max_pos][head_dim/4]: cos(p * inv_freq[i]). head_dim is a multiple of 4
// and every position lies in [0, max_pos).
struct Rope2dArgs {
  float* x = nullptr;
  int ld = 0;
  int heads = 0;
  int head_dim = 0;
  const int32_t* pos_y = nullptr;
  const int32_t* pos_x = nullptr;
  const float* cos_table = nullptr;
  const float* sin_table = nullptr;
};
void rope2d_f32(const Rope2dArgs& args, int row_begin, int row_end);
// Fills the tables for positions [0, max_pos): inv_freq[i] = f0 / base^(2i / (head_dim/2)).
void rope2d_tables(int head_dim, int max_pos, float base, float f0, float* cos_table, float* sin_table);

// MAE 2-D sin-cos embedding for a grid_h x grid_w grid, [grid_h*grid_w][dim]: the first dim/2
// channels encode the column, the second dim/2 the row, each as [sin(p w_k), cos(p w_k)],
// w_k = 10000^(-k / (dim/4)): dim/4 sines then dim/4 cosines (concatenated, not interleaved).
// dim is a multiple of 4.
void cosine_pos_embed_2d(int dim, int grid_h, int grid_w, float* out);

// ---- convolutions (NHWC) -----------------------------------------------------------------------
// out[oy][ox][co] = bias[co] + sum in[oy*s + ky - pad][ox*s + kx - pad][ci] * w[co][ky][kx][ci]
//                   (+ residual[oy][ox][co] when residual is not null), zero padding.
// Output rows [oy_begin, oy_end). Output size: (in + 2 pad - k) / s + 1 (0 when in + 2 pad < k).
// residual may alias out (each element's residual is read just before that element is written).
struct Conv2dArgs {
  const float* in = nullptr;
  int in_h = 0, in_w = 0, in_c = 0;
  const float* w = nullptr;
  const float* bias = nullptr;  // may be null
  int out_c = 0;
  int kernel = 1, stride = 1, pad = 0;
  float* out = nullptr;         // [out_h][out_w][out_c]
  const float* residual = nullptr;
  bool relu = false;            // out = v < 0 ? 0 : v (torch.relu), v = acc + bias + residual
};
int conv2d_out_size(int in, int kernel, int stride, int pad);
void conv2d_nhwc_f32(const Conv2dArgs& args, int oy_begin, int oy_end);

// Transposed convolution without padding: out[iy*s + ky][ix*s + kx][co] +=
//   sum_ci in[iy][ix][ci] * w[ky][kx][co][ci], plus bias once per output pixel.
// Output size (in - 1) * s + k. Output rows [oy_begin, oy_end) are computed completely (gathered
// from every input row that reaches them), so ranges can run on different threads. The "+=" above
// is the scatter definition: out is overwritten (bias + the sum of every tap), never read.
struct ConvTranspose2dArgs {
  const float* in = nullptr;
  int in_h = 0, in_w = 0, in_c = 0;
  const float* w = nullptr;
  const float* bias = nullptr;
  int out_c = 0;
  int kernel = 2, stride = 2;
  float* out = nullptr;
};
int conv_transpose2d_out_size(int in, int kernel, int stride);
void conv_transpose2d_nhwc_f32(const ConvTranspose2dArgs& args, int oy_begin, int oy_end);

// Bilinear resize of an NHWC map, output rows [oy_begin, oy_end).
// align_corners=true:  src = dst * (in - 1) / (out - 1)   (DPT upsampling)
// align_corners=false: src = (dst + 0.5) * in / out - 0.5, clamped at 0 (PyTorch, no antialias)
void resize_bilinear_nhwc_f32(const float* in, int in_h, int in_w, int channels, float* out,
                              int out_h, int out_w, bool align_corners, int oy_begin, int oy_end);

// ---- input -------------------------------------------------------------------------------------
// An 8-bit RGB or BGR image (3 bytes a pixel, rows `stride` bytes apart) to the patch matrix the
// patch-embedding GEMM reads: row t = patch (t / grid_w, t % grid_w), columns (ky, kx, c) with c in
// RGB order, value (pixel / 255 - mean[c]) / std[c]. When the image size differs from the model's
// (grid * patch) it is resized bilinearly (align_corners=false, as PyTorch without antialias) on the
// [0, 1] values first. Patch rows [t_begin, t_end).
struct PatchifyArgs {
  const uint8_t* image = nullptr;
  int width = 0, height = 0;
  std::ptrdiff_t stride = 0;  // bytes between rows
  bool bgr = false;
  int patch = 16;
  int grid_h = 0, grid_w = 0;
  const float* mean = nullptr;  // 3 values
  const float* std = nullptr;   // 3 values
  float* patches = nullptr;     // [grid_h*grid_w][patch*patch*3]
};
void patchify_image(const PatchifyArgs& args, int t_begin, int t_end);

// ---- depth -------------------------------------------------------------------------------------
// depth = 1 / (1/max_depth + (1/min_depth - 1/max_depth) * sigmoid(x)), out of place; n values.
void sigmoid_disparity_to_depth(const float* x, float* depth, std::size_t n, float min_depth,
                                float max_depth);

}  // namespace dvo::kernels::ref

// ---- self-check (runtime/src/stages/self_check.cc, docs/EVALUATION.md) -------------------------
// The run-time consistency check of a frame against the previous one, without gradients: the
// previous frame is warped into the current view with the current depth and T_prev_cur.
namespace dvo::kernels::ref {

// Grey levels: Rec. 601 luma of the [0, 1] RGB values.
constexpr float kGreyR = 0.299f, kGreyG = 0.587f, kGreyB = 0.114f;
// Points closer than this (model units) to the previous camera's plane are not projected.
constexpr float kSelfCheckMinZ = 1e-6f;

// Grey [0, 1] copy of an 8-bit RGB/BGR image (3 bytes a pixel, rows `stride` bytes apart) at
// out_w x out_h: resized bilinearly as patchify_image resizes (align_corners=false, no
// antialias), copied when the sizes agree. Output rows [y_begin, y_end) of grey[out_h][out_w].
void image_to_grey(const uint8_t* image, int width, int height, std::ptrdiff_t stride, bool bgr, float* grey,
                   int out_w, int out_h, int y_begin, int y_end);

// Bilinear sample of map[height][width] at (x, y), pixel centres at integer coordinates. False (and
// *out untouched) outside [0, width-1] x [0, height-1] or for a NaN position.
bool sample_bilinear(const float* map, int width, int height, float x, float y, float* out);

// Rotation R [3][3] row-major of axis-angle (rx, ry, rz): Rodrigues in double, the series below
// |r| = 1e-4. The one implementation the session, the self-check and the pose refinement share.
void axis_angle_to_rotation(double rx, double ry, double rz, double R[9]);

// Rigid transform [R | t] (3x4 row-major) of axis-angle rx ry rz and translation tx ty tz
// (axis_angle_to_rotation, rounded to float: the session's pose_matrix).
void pose6_to_matrix(const float pose6[6], float out[12]);

// Per pixel p = (x, y) of the current frame with depth d > 0: X = d K^-1 (x, y, 1),
// X_prev = R X + t (pose = T_prev_cur), (u, v) = projection of X_prev; the pixel is valid when
// z_prev > kSelfCheckMinZ, (u, v) lies inside the image and the previous depth sampled there D' > 0.
// On valid pixels: D_diff = |z_prev - D'| / (z_prev + D'), photometric error e = |grey(p) -
// prev_grey(u, v)| (bilinear), agreement a = max(0, 1 - e / photo_tau), score = a if D_diff <
// max_ddiff else 0; confidence = 1 - D_diff (0 on invalid pixels). Rows [y_begin, y_end) of the
// confidence map (when not null) and of row_stats: per row kSelfCheckRowStats sums (valid pixels,
// score, e, D_diff, pixels with D_diff < max_ddiff).
constexpr int kSelfCheckRowStats = 5;
struct SelfCheckArgs {
  const float* depth = nullptr;       // current depth [height][width]
  const float* prev_depth = nullptr;  // previous frame's depth
  const float* grey = nullptr;        // current grey [0, 1]
  const float* prev_grey = nullptr;   // previous grey
  int width = 0, height = 0;
  float fx = 0, fy = 0, cx = 0, cy = 0;  // at this resolution
  float pose[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};  // T_prev_cur, [R | t] row-major
  float max_ddiff = 0.15f;
  float photo_tau = 0.1f;
  float* confidence = nullptr;  // [height][width] or null
  double* row_stats = nullptr;  // [height][kSelfCheckRowStats]
};
void self_check_rows(const SelfCheckArgs& args, int y_begin, int y_end);

// The frame's figures from the per-row sums, reduced in row order: quality = sum of scores /
// (width * height) (pixels that leave the view count as 0), valid_fraction = valid / pixels,
// photometric = mean e, ddiff = mean D_diff, consistent_fraction = share of valid pixels with
// D_diff < max_ddiff (the last three over valid pixels, 0 when there are none).
struct SelfCheckScore {
  float quality = 0, valid_fraction = 0, photometric = 0, ddiff = 0, consistent_fraction = 0;
};
SelfCheckScore self_check_reduce(const double* row_stats, int width, int height);

}  // namespace dvo::kernels::ref

// ---- photometric pose refinement (runtime/src/stages/pose_refine.cc, docs/API.md) --------------
// Gauss-Newton on the grey-level difference between the current frame and the previous frame
// warped into it through the current depth, started from the pose head's T_prev_cur. Not in the
// paper: direct visual odometry on the network's depth (models/crocodvo/pose_refine.py is the
// reference these compute in the same order, per-pixel work in double).
namespace dvo::kernels::ref {

constexpr int kPoseRefineLevels = 3;         // full resolution and two 2x2-averaged levels
constexpr int kPoseRefineIterations = 3;     // Gauss-Newton steps per level at most
constexpr int kPoseRefineFinestIterations = 3; // on the finest level: the coarser ones do the travel
constexpr double kPoseRefineConverged = 1e-3; // a step lowering the mean cost by less than this share ends a level
constexpr double kPoseRefineHuber = 0.05;    // grey levels in [0, 1]
constexpr double kPoseRefineDamping = 1e-3;  // Levenberg: H + damping * diag(H)
constexpr double kPoseRefineMinValid = 0.25; // a level seeing fewer pixels than this share is skipped
constexpr double kPoseRefineStillMargin = 0.02; // share of the pixels a motion must explain beyond the identity
// Per row: the 21 entries of H's upper triangle (row-major), the 6 of the gradient, the Huber cost,
// the valid pixel count and the inlier count (valid, |r| <= kPoseRefineHuber).
constexpr int kPoseRefineRowStats = 30;

// dst[(h/2)][(w/2)] = 2x2 box average of src[h][w] (odd last row / column dropped), rows
// [y_begin, y_end) of dst; float, summed as ((a + b) + (c + d)) * 0.25.
void downsample2x2(const float* src, int width, int height, float* dst, int y_begin, int y_end);

// Central differences 0.5 (I[x+1] - I[x-1]) and 0.5 (I[y+1] - I[y-1]), neighbours clamped at the
// border; rows [y_begin, y_end).
void image_gradients(const float* image, int width, int height, float* grad_x, float* grad_y, int y_begin,
                     int y_end);

// One level's normal equations at `pose` (T_prev_cur, [R | t] row-major, double) for the left
// update (w, v): T <- [exp(w) R | exp(w) t + v]. Per pixel of the current frame with depth d:
// P = R d K^-1 (x, y, 1) + t, valid when P.z > kSelfCheckMinZ and its projection (u, v) lies in
// [0, w-1] x [0, h-1]; r = prev_grey(u, v) - grey(x, y) (bilinear, double), Huber weight and cost
// (kPoseRefineHuber), J = (P x g, g) with g = dr/dP from the sampled previous-frame gradients.
struct PoseRefineArgs {
  const float* grey = nullptr;       // current frame [height][width]
  const float* prev_grey = nullptr;  // previous frame
  const float* prev_grad_x = nullptr;
  const float* prev_grad_y = nullptr;
  const float* depth = nullptr;      // current depth
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;  // at this level's resolution
  double pose[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
  double* row_stats = nullptr;  // [height][kPoseRefineRowStats]
  bool cost_only = false;       // only the cost and the counts (H and g left zero): a level's last pass
};
void pose_refine_rows(const PoseRefineArgs& args, int y_begin, int y_end);

// The rows' sums in row order: H [6][6] (symmetric), gradient [6], cost, valid and inlier pixels.
struct PoseRefineSums {
  double H[36] = {0};
  double g[6] = {0};
  double cost = 0, valid = 0, inliers = 0;
};
PoseRefineSums pose_refine_reduce(const double* row_stats, int height);

// The damped Gauss-Newton step -(H + damping diag H)^-1 g (Cholesky); false when the system is
// not positive definite (the pose is then kept).
bool pose_refine_step(const PoseRefineSums& sums, double step[6]);

// pose <- [exp(w) R | exp(w) t + v] for step = (w, v) (Rodrigues as pose6_to_matrix).
void pose_refine_apply(const double step[6], double pose[12]);

// Axis-angle of a rotation ([R | t] row-major, the rotation part), the angle in [0, pi]: the inverse
// of pose6_to_matrix for angles up to pi (w = vee(R - R^T) / 2 scaled by theta / sin theta,
// theta = atan2(|w|, (tr R - 1) / 2); at theta ~ pi the axis comes from (R + I) / 2).
void matrix_to_axis_angle(const double pose[12], double axis_angle[3]);

}  // namespace dvo::kernels::ref
