/* Firmware-style integration of the CroCo-DVO runtime (C99; docs/DEPLOYMENT.md, "firmware pattern").
 *
 *   - No filesystem: the .dvo model is linked into the image (firmware_blobs.c, DVO_EMBED: .incbin
 *     into a 64-byte aligned read-only section) and opened in place with dvo_model_open_memory.
 *   - One static arena: FIRMWARE_ARENA_BYTES, fixed at compile time; at start-up
 *     dvo_session_arena_size says what the session needs and the demo refuses to start if the
 *     buffer is smaller.
 *   - One thread: num_threads = 1, the runtime creates no thread and runs on the caller.
 *   - No heap after start-up: opening the model and creating the session allocate their
 *     bookkeeping once; the frame loop allocates nothing. The test build counts it
 *     (FIRMWARE_COUNT_ALLOCATIONS, alloc_count.c) and fails on any allocation in the loop.
 *
 * The "camera" replays frames linked into the image (in the tests: tests/golden's frames) and each
 * result is compared with the expected outputs linked beside them (the PyTorch golden outputs the
 * native suite checks too), within the fp32 parity budget. A product replaces camera_frame() and
 * check_frame() and keeps the rest.
 *
 * Exit status 0 and "firmware_demo: PASS" when every frame matched.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "dvo/dvo.h"
#include "embed.h"
#ifdef FIRMWARE_COUNT_ALLOCATIONS
#include "firmware_alloc.h"
#endif

/* ---- what the image contains (firmware_blobs.c) ------------------------------------------- */
DVO_EMBED_DECLARE(dvo_fw_model);
DVO_EMBED_DECLARE(dvo_fw_frame0);
DVO_EMBED_DECLARE(dvo_fw_frame1);
DVO_EMBED_DECLARE(dvo_fw_frame2);
DVO_EMBED_DECLARE(dvo_fw_expected); /* per frame: depth[h*w], pose6[6], pose[16], float32 */

#define NUM_FRAMES 3
#define PASSES 2 /* the stream twice, with dvo_session_reset between: the same results again */
#define PARITY_BUDGET 1e-4 /* relative L2, the fp32 budget of tests/cpp/test_parity.cc */

/* ---- the arena: a static buffer, sized at compile time ------------------------------------ */
#ifndef FIRMWARE_ARENA_BYTES
#define FIRMWARE_ARENA_BYTES (2u * 1024u * 1024u)
#endif
static uint8_t g_arena[FIRMWARE_ARENA_BYTES] __attribute__((aligned(DVO_ALIGNMENT)));

static const uint8_t* camera_frame(int i) {
  static const unsigned char* const frames[NUM_FRAMES] = {dvo_fw_frame0, dvo_fw_frame1, dvo_fw_frame2};
  return frames[i % NUM_FRAMES];
}

static double rel_l2(const float* a, const float* b, size_t n) {
  double num = 0.0, den = 0.0;
  size_t i;
  for (i = 0; i < n; ++i) {
    const double d = (double)a[i] - (double)b[i];
    num += d * d;
    den += (double)b[i] * (double)b[i];
  }
  return sqrt(num) / (den > 1e-60 ? sqrt(den) : 1e-30);
}

/* Compares one frame's result with the expected record; returns 1 when within budget. */
static int check_frame(const dvo_frame_result* r, int pass, int i, int width, int height) {
  const size_t depth_n = (size_t)width * (size_t)height;
  const float* e = (const float*)(const void*)dvo_fw_expected + (size_t)i * (depth_n + 6 + 16);
  double num = 0.0, den = 0.0, depth_err, pose_err = 0.0;
  int y, x, ok;
  if (r->depth_width != width || r->depth_height != height) {
    printf("firmware_demo: pass %d frame %d: depth is %dx%d, expected %dx%d\n", pass, i, r->depth_width,
           r->depth_height, width, height);
    return 0;
  }
  /* rows of r->depth are depth_stride floats apart: compare row by row */
  for (y = 0; y < height; ++y)
    for (x = 0; x < width; ++x) {
      const double got = r->depth[(size_t)y * (size_t)r->depth_stride + (size_t)x];
      const double want = e[(size_t)y * (size_t)width + (size_t)x];
      num += (got - want) * (got - want);
      den += want * want;
    }
  depth_err = sqrt(num) / (den > 1e-60 ? sqrt(den) : 1e-30);
  if (i > 0) {
    const double e6 = rel_l2(r->pose6, e + depth_n, 6);
    const double e16 = rel_l2(r->pose, e + depth_n + 6, 16);
    pose_err = e6 > e16 ? e6 : e16;
  }
  ok = depth_err <= PARITY_BUDGET && pose_err <= PARITY_BUDGET && r->is_first_frame == (i == 0);
  printf("firmware_demo: pass %d frame %d: depth rel L2 %.2e, pose rel L2 %.2e %s\n", pass, i, depth_err,
         pose_err, ok ? "ok" : "MISMATCH");
  return ok;
}

static int fail(const char* what, dvo_status s) {
  printf("firmware_demo: FAIL: %s: %s: %s\n", what, dvo_status_name(s), dvo_last_error());
  return 1;
}

#ifdef __linux__
/* The image's extent, from the symbols the GNU linker defines for every executable: code up to
 * etext, then read-only data and data up to edata (the embedded model and frames among them),
 * then bss up to end (the static arena among it). */
extern const char __executable_start[], etext[], edata[], end[];

static unsigned long kib_between(const char* lo, const char* hi) {
  return (unsigned long)(((size_t)(hi - lo) + 1023u) / 1024u);
}

/* The process's peak resident memory in KiB (VmHWM of /proc/self/status), -1 when unknown: on a
 * board without a kernel the same figure is the linker map's sections plus the heap's peak. */
static long peak_resident_kib(void) {
  char line[256];
  long kib = -1;
  FILE* f = fopen("/proc/self/status", "r");
  if (!f) return -1;
  while (fgets(line, sizeof(line), f))
    if (strncmp(line, "VmHWM:", 6) == 0) kib = strtol(line + 6, NULL, 10);
  fclose(f);
  return kib;
}
#endif

int main(void) {
  dvo_model* model = NULL;
  dvo_session* session = NULL;
  dvo_model_info info;
  dvo_session_options opt;
  dvo_arena_info arena;
  dvo_status s;
  size_t frame_bytes, expected_bytes;
  int pass, i, matched = 0;
#ifdef FIRMWARE_COUNT_ALLOCATIONS
  unsigned long startup_allocs, loop_allocs;
#endif

  /* ---- start-up: everything that may allocate happens here, once --------------------------- */
  printf("firmware_demo: runtime %s, model linked in: %lu bytes at %p\n", dvo_version_string(),
         (unsigned long)DVO_EMBED_SIZE(dvo_fw_model), (const void*)dvo_fw_model);
  if (((uintptr_t)dvo_fw_model % DVO_ALIGNMENT) != 0) {
    printf("firmware_demo: FAIL: the linked model is not %d-byte aligned\n", DVO_ALIGNMENT);
    return 1;
  }
  s = dvo_model_open_memory(dvo_fw_model, DVO_EMBED_SIZE(dvo_fw_model), &model);
  if (s != DVO_OK) return fail("dvo_model_open_memory", s);
  dvo_model_get_info(model, &info);

  frame_bytes = (size_t)info.width * (size_t)info.height * 3;
  expected_bytes = (size_t)NUM_FRAMES * ((size_t)info.width * (size_t)info.height + 6 + 16) * sizeof(float);
  if (DVO_EMBED_SIZE(dvo_fw_frame0) != frame_bytes || DVO_EMBED_SIZE(dvo_fw_frame1) != frame_bytes ||
      DVO_EMBED_SIZE(dvo_fw_frame2) != frame_bytes || DVO_EMBED_SIZE(dvo_fw_expected) != expected_bytes) {
    printf("firmware_demo: FAIL: linked frames / expected outputs do not fit a %dx%d model\n", info.width,
           info.height);
    dvo_model_close(model);
    return 1;
  }

  opt = dvo_session_default_options();
  opt.num_threads = 1;
  opt.pose_symmetric = 0; /* the paper's head: what the golden file this demo checks against holds */
  s = dvo_session_arena_size(model, &opt, &arena);
  if (s != DVO_OK) return fail("dvo_session_arena_size", s);
  printf("firmware_demo: model %s (%s) %dx%d, kernels %s; arena %lu bytes needed (lower bound %lu), "
         "static buffer %lu bytes\n",
         info.name, info.variant, info.width, info.height, info.kernels, (unsigned long)arena.arena_bytes,
         (unsigned long)arena.lower_bound_bytes, (unsigned long)sizeof(g_arena));
  if (arena.arena_bytes > sizeof(g_arena)) {
    printf("firmware_demo: FAIL: FIRMWARE_ARENA_BYTES is %lu, this model needs %lu: raise it\n",
           (unsigned long)sizeof(g_arena), (unsigned long)arena.arena_bytes);
    dvo_model_close(model);
    return 1;
  }
  opt.arena = g_arena;
  opt.arena_size = sizeof(g_arena);
  s = dvo_session_create(model, &opt, &session);
  if (s != DVO_OK) return fail("dvo_session_create", s);

  /* ---- the frame loop: no allocation from here on ------------------------------------------- */
#ifdef FIRMWARE_COUNT_ALLOCATIONS
  startup_allocs = firmware_allocations();
#endif
  for (pass = 0; pass < PASSES; ++pass) {
    if (pass > 0 && (s = dvo_session_reset(session)) != DVO_OK) return fail("dvo_session_reset", s);
    for (i = 0; i < NUM_FRAMES; ++i) {
      dvo_image img;
      dvo_frame_result r;
      img.data = camera_frame(i);
      img.width = info.width;
      img.height = info.height;
      img.stride_bytes = info.width * 3;
      s = dvo_session_push_frame(session, &img, &r);
      if (s != DVO_OK) return fail("dvo_session_push_frame", s);
      matched += check_frame(&r, pass, i, info.width, info.height);
    }
  }
#ifdef FIRMWARE_COUNT_ALLOCATIONS
  loop_allocs = firmware_allocations() - startup_allocs;
  printf("firmware_demo: heap allocations: %lu at start-up, %lu in the frame loop (%d frames)\n", startup_allocs,
         loop_allocs, PASSES * NUM_FRAMES);
#endif

  dvo_session_destroy(session);
  dvo_model_close(model);
#ifdef __linux__
  /* What a firmware budget needs beside the arena: the whole process at its peak, the model in
   * the image and the packed weights made at open included (kernels other than the reference). */
  printf("firmware_demo: peak resident %ld KiB; model in the image %lu KiB, weights packed at open %lu KiB, "
         "arena %lu KiB\n",
         peak_resident_kib(), (unsigned long)(DVO_EMBED_SIZE(dvo_fw_model) / 1024),
         (unsigned long)(info.packed_bytes / 1024), (unsigned long)(sizeof(g_arena) / 1024));
  printf("firmware_demo: image %lu KiB: code %lu KiB, read-only data and data %lu KiB (model %lu KiB, frames and "
         "expected outputs %lu KiB), bss %lu KiB (arena %lu KiB)\n",
         kib_between(__executable_start, end), kib_between(__executable_start, etext), kib_between(etext, edata),
         (unsigned long)(DVO_EMBED_SIZE(dvo_fw_model) / 1024),
         (unsigned long)((DVO_EMBED_SIZE(dvo_fw_frame0) + DVO_EMBED_SIZE(dvo_fw_frame1) +
                          DVO_EMBED_SIZE(dvo_fw_frame2) + DVO_EMBED_SIZE(dvo_fw_expected)) / 1024),
         kib_between(edata, end), (unsigned long)(sizeof(g_arena) / 1024));
#endif

  if (matched != PASSES * NUM_FRAMES) {
    printf("firmware_demo: FAIL: %d of %d frames outside the parity budget\n", PASSES * NUM_FRAMES - matched,
           PASSES * NUM_FRAMES);
    return 1;
  }
#ifdef FIRMWARE_COUNT_ALLOCATIONS
  if (loop_allocs != 0) {
    printf("firmware_demo: FAIL: the frame loop allocated\n");
    return 1;
  }
#endif
  printf("firmware_demo: PASS (kernels %s)\n", info.kernels);
  return 0;
}
