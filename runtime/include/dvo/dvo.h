/* CroCo-DVO runtime: monocular depth and visual odometry from a video stream.
 *
 * The one public header. C99, opaque handles, status codes; nothing here throws.
 *
 *   dvo_model*   an opened .dvo file (or a caller's buffer holding one). Read-only once opened:
 *                several sessions, on several threads, may share one model.
 *   dvo_session* one video stream: an arena holding every buffer, a thread pool, the previous
 *                frame's tokens. push_frame returns the new frame's depth and the camera motion
 *                since the previous frame. One thread at a time per session.
 *
 * Errors: every call that can fail returns a dvo_status; dvo_last_error() gives a readable message
 * for the last failure on the calling thread (valid until that thread's next failing call).
 *
 * Conventions (docs/API.md):
 *   Depth: float per pixel, row-major, in the model's units. A self-supervised monocular model
 *     predicts depth up to an unknown scale: treat it as relative unless the model was trained
 *     with metric supervision. Values lie in [min_depth, max_depth] of the model (dvo_model_info).
 *   Pose: T_prev_cur, the current camera's pose in the previous camera's frame:
 *     X_prev = R * X_cur + t (camera axes x right, y down, z forward). A trajectory is the
 *     running product T_world_cur = T_world_prev * T_prev_cur.
 *     Given as a 4x4 row-major matrix and as 6 numbers (axis-angle rx ry rz in radians, tx ty tz).
 *   First frame of a stream (and after dvo_session_reset): there is no previous frame, so the
 *     frame is decoded against itself (cross view = the same frame), the pose is the identity,
 *     and result.is_first_frame = 1.
 */
#ifndef DVO_DVO_H
#define DVO_DVO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#if defined(_WIN32)
#define DVO_API
#else
#define DVO_API __attribute__((visibility("default")))
#endif

#define DVO_VERSION_MAJOR 0
#define DVO_VERSION_MINOR 3
#define DVO_VERSION_PATCH 0

/* The .dvo format version this runtime writes and reads (newer minors read, newer majors refused). */
#define DVO_FORMAT_VERSION_MAJOR 1
#define DVO_FORMAT_VERSION_MINOR 1

/* Buffers passed to the runtime (a model in memory, an arena) must be aligned to this. */
#define DVO_ALIGNMENT 64

typedef enum dvo_status {
  DVO_OK = 0,
  DVO_ERROR_INVALID_ARGUMENT = 1, /* null pointer, bad size, stride or option */
  DVO_ERROR_IO = 2,               /* file cannot be opened, read or mapped */
  DVO_ERROR_INVALID_MODEL = 3,    /* not a .dvo file, truncated, corrupt, inconsistent */
  DVO_ERROR_UNSUPPORTED = 4,      /* newer format major version, or a feature this build lacks */
  DVO_ERROR_OUT_OF_MEMORY = 5,
  DVO_ERROR_BUFFER_TOO_SMALL = 6, /* caller's arena smaller than dvo_session_arena_size says */
  DVO_ERROR_INTERNAL = 7
} dvo_status;

typedef struct dvo_model dvo_model;
typedef struct dvo_session dvo_session;

typedef enum dvo_pixel_format { DVO_PIXEL_RGB8 = 0, DVO_PIXEL_BGR8 = 1 } dvo_pixel_format;

DVO_API const char* dvo_status_name(dvo_status status);
/* Message of the last failing call on this thread, "" if none. */
DVO_API const char* dvo_last_error(void);
/* Runtime library version, "MAJOR.MINOR.PATCH". */
DVO_API const char* dvo_version_string(void);

/* ---- model -------------------------------------------------------------------------------- */

/* Kernel families (docs/KERNELS.md). AUTO picks the fastest this CPU runs, unless the
 * environment variable DVO_KERNELS names a family (reference, x86_avx2, x86_vnni, arm_neon,
 * arm_dotprod): that is how tests and benches pin one without code changes. */
typedef enum dvo_kernels {
  DVO_KERNELS_AUTO = 0,
  DVO_KERNELS_REFERENCE = 1,
  DVO_KERNELS_X86_AVX2 = 2,
  DVO_KERNELS_X86_VNNI = 3,
  DVO_KERNELS_ARM_NEON = 4,
  DVO_KERNELS_ARM_DOTPROD = 5,
  DVO_KERNELS_ARM_I8MM = 6
} dvo_kernels;

typedef struct dvo_model_options {
  dvo_kernels kernels; /* default DVO_KERNELS_AUTO; a family this CPU cannot run is refused */
} dvo_model_options;

DVO_API dvo_model_options dvo_model_default_options(void);

/* Opens and verifies a .dvo file; weights are used in place from a read-only memory map. */
DVO_API dvo_status dvo_model_open_file(const char* path, dvo_model** out_model);
/* Same from the caller's memory (zero copy): `data` must be DVO_ALIGNMENT-aligned and stay valid
 * and unchanged until dvo_model_close. */
DVO_API dvo_status dvo_model_open_memory(const void* data, size_t size, dvo_model** out_model);
/* The same with options (null = dvo_model_default_options()). Weights are packed for the chosen
 * kernel family once, here; a file pre-packed for that family is used in place. */
DVO_API dvo_status dvo_model_open_file_ex(const char* path, const dvo_model_options* options,
                                          dvo_model** out_model);
DVO_API dvo_status dvo_model_open_memory_ex(const void* data, size_t size, const dvo_model_options* options,
                                            dvo_model** out_model);
/* Closes a model; every session created from it must have been destroyed. Null is ignored. */
DVO_API void dvo_model_close(dvo_model* model);

typedef struct dvo_model_info {
  int format_version_major;
  int format_version_minor;
  int width;  /* the resolution the model runs at */
  int height;
  int patch_size;
  int enc_dim, enc_depth, enc_heads;
  int dec_dim, dec_depth, dec_heads;
  int rope;        /* 1: RoPE positions, 0: cosine embeddings */
  int dpt;         /* 1: DPT depth head, 0: linear head */
  int adapter_dim; /* 0: no adapters */
  float min_depth, max_depth;
  size_t weight_bytes;
  int num_tensors;
  char name[64];
  char variant[32];
  /* The remaining widths a FLOP count needs (dvo_bench). DPT fields are 0 for a linear head. */
  int enc_mlp_dim, dec_mlp_dim;
  int pose_hidden_dim;
  int dpt_hooks[4];      /* indices into [enc blocks 0..enc_depth-1, dec blocks 0..dec_depth-1] */
  int dpt_layer_dims[4];
  int dpt_feature_dim, dpt_last_dim;
  /* How the model runs here. */
  char kernels[16];          /* the kernel family, e.g. "x86_vnni" or "reference" */
  int layers_packed_at_load; /* weight tensors repacked at open (file not pre-packed for this family) */
  size_t packed_bytes;       /* heap bytes those layers take, with the norms and biases copied
                                beside them when every layer of a mapped file is repacked */
  double load_ms;            /* wall time of the open: map, verify, bind, pack */
} dvo_model_info;

DVO_API dvo_status dvo_model_get_info(const dvo_model* model, dvo_model_info* out_info);

/* ---- session ------------------------------------------------------------------------------ */

typedef struct dvo_session_options {
  int num_threads;                 /* default 2; 1 runs on the calling thread, no thread created */
  int input_width, input_height;   /* frames' size; 0 = the model's. Other sizes are resized. */
  dvo_pixel_format pixel_format;   /* default DVO_PIXEL_RGB8 */
  void* arena;                     /* optional caller memory, DVO_ALIGNMENT-aligned; null: the
                                      session allocates its own, once, at creation */
  size_t arena_size;               /* bytes at `arena`; at least dvo_session_arena_size's figure */
  /* Run-time self-check (docs/EVALUATION.md): 1 warps the previous frame into the current view
   * after every frame and reports result.quality and result.confidence; default 0 (off: no
   * extra memory, no extra work). Needs the camera intrinsics below. */
  int self_check;
  float fx, fy, cx, cy;            /* pinhole intrinsics in pixels at the MODEL's resolution
                                      (dvo_model_info width x height, pixel centres at integer
                                      coordinates); 0 = unknown: self_check = 1 and
                                      pose_refine = 1 are then refused */
  /* Photometric pose refinement (docs/API.md): 1 corrects the pose head's T_prev_cur by
   * Gauss-Newton on the grey-level difference between the frame and the previous frame warped
   * through the frame's depth (direct visual odometry on the network's depth, three pyramid
   * levels, from the best of the head's pose, the identity and the previous step) and reports
   * result.pose_confidence. Not in the paper; default 0 (the model's own pose). Needs the
   * intrinsics. */
  int pose_refine;
  /* Pose sanity (docs/API.md): 1 (default) also runs the pose head on the reversed pair and
   * reports (head(prev, cur) - head(cur, prev)) / 2 of the two 6-vectors, so the same frame pushed
   * twice gives the identity and the pair (b, a) the inverse rotation of (a, b); about 1 % of a
   * frame. 0: the paper's head alone (what the PyTorch model computes). */
  int pose_symmetric;
} dvo_session_options;

DVO_API dvo_session_options dvo_session_default_options(void);

typedef struct dvo_arena_info {
  size_t arena_bytes;        /* what a session with these options uses, exactly */
  size_t lower_bound_bytes;  /* the liveness lower bound: peak of simultaneously live buffers */
  size_t persistent_bytes;   /* part kept across frames (token cache, outputs) */
  int num_buffers;           /* buffers placed in the arena */
} dvo_arena_info;

/* The arena a session would use, without creating it. */
DVO_API dvo_status dvo_session_arena_size(const dvo_model* model, const dvo_session_options* options,
                                          dvo_arena_info* out_info);

DVO_API dvo_status dvo_session_create(const dvo_model* model, const dvo_session_options* options,
                                      dvo_session** out_session);
/* Stops the session's threads and frees what it allocated. Null is ignored. */
DVO_API void dvo_session_destroy(dvo_session* session);
/* Forgets the previous frame: the next push_frame starts a new stream. */
DVO_API dvo_status dvo_session_reset(dvo_session* session);

typedef struct dvo_image {
  const uint8_t* data;
  int width, height;    /* must equal the session's input size */
  int stride_bytes;     /* bytes from one row to the next, >= 3 * width */
} dvo_image;

typedef struct dvo_frame_result {
  const float* depth;   /* owned by the session, valid until the next push_frame/reset/destroy */
  int depth_width, depth_height;
  int depth_stride;     /* floats between rows */
  float pose[16];       /* T_prev_cur, 4x4 row-major */
  float pose6[6];       /* rx ry rz (axis-angle, radians), tx ty tz */
  int is_first_frame;
  uint64_t frame_index; /* 0-based since creation or reset */
  /* Self-check (options.self_check = 1; docs/EVALUATION.md). quality in [0, 1]: the share of the
   * frame's pixels that the previous frame explains (geometrically consistent, D_diff < 0.15,
   * weighted by photometric agreement); -1 when not computed (self-check off, or the first frame
   * of a stream). confidence: m_s = 1 - D_diff per pixel (0 where the warp is invalid), the depth's
   * size and stride, owned by the session like depth; null when the self-check is off. */
  float quality;
  const float* confidence;
  /* Pose refinement (options.pose_refine = 1; docs/API.md): the share in [0, 1] of the frame's
   * pixels the refined pose explains (seen in the previous frame, grey-level residual within the
   * refinement's Huber threshold); -1 when not computed (refinement off, a stream's first frame). */
  float pose_confidence;
} dvo_frame_result;

/* Runs the encoder once on the new frame, decodes it against the previous frame's cached tokens,
 * and estimates the relative pose. No heap allocation. */
DVO_API dvo_status dvo_session_push_frame(dvo_session* session, const dvo_image* image,
                                          dvo_frame_result* out_result);

typedef struct dvo_session_stats {
  uint64_t frames;           /* frames pushed since creation */
  uint64_t encoder_runs;     /* encoder passes since creation: one per frame */
  size_t arena_bytes;        /* bytes the session's buffers span */
  size_t lower_bound_bytes;
  int num_threads;
  /* wall time of the last frame per stage, milliseconds */
  double last_preprocess_ms, last_encoder_ms, last_decoder_ms, last_depth_head_ms, last_pose_head_ms;
  double last_pose_refine_ms; /* 0 with pose_refine off and on a stream's first frame */
} dvo_session_stats;

DVO_API dvo_status dvo_session_get_stats(const dvo_session* session, dvo_session_stats* out_stats);

#ifdef __cplusplus
}
#endif

#endif /* DVO_DVO_H */
