/* An application outside the runtime's tree, built against the installed package only
 * (test deploy.consumer: find_package(dvo) with dvo::dvo and dvo::dvo_static, and pkg-config with
 * dvo.pc and dvo-static.pc). C99, the public header and nothing else.
 *
 *   consumer MODEL.dvo EXPECTED.bin FRAME0.rgb FRAME1.rgb ...
 *
 * Opens the model from its file (mmap), streams the RGB8 frames through a 2-thread session and
 * compares depth and pose with EXPECTED.bin (tests/golden layout) within the fp32 budget.
 * Prints "consumer: PASS" and exits 0 when every frame matches. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <dvo/dvo.h>

#define BUDGET 1e-4

static void* read_all(const char* path, size_t* size) {
  FILE* f = fopen(path, "rb");
  void* data = NULL;
  long n;
  if (!f) return NULL;
  if (fseek(f, 0, SEEK_END) == 0 && (n = ftell(f)) > 0 && fseek(f, 0, SEEK_SET) == 0) {
    data = malloc((size_t)n);
    if (data && fread(data, 1, (size_t)n, f) != (size_t)n) {
      free(data);
      data = NULL;
    }
    *size = (size_t)n;
  }
  fclose(f);
  return data;
}

static double rel_l2(const float* a, const float* b, size_t n) {
  double num = 0.0, den = 0.0;
  size_t i;
  for (i = 0; i < n; ++i) {
    num += ((double)a[i] - b[i]) * ((double)a[i] - b[i]);
    den += (double)b[i] * b[i];
  }
  return sqrt(num) / (den > 1e-60 ? sqrt(den) : 1e-30);
}

int main(int argc, char** argv) {
  dvo_model* model = NULL;
  dvo_session* session = NULL;
  dvo_model_info info;
  dvo_session_options opt;
  dvo_status s;
  float* expected;
  size_t expected_size = 0, per_frame;
  char version[32];
  int frames = argc - 3, i, bad = 0;

  if (argc < 4) {
    fprintf(stderr, "usage: %s MODEL.dvo EXPECTED.bin FRAME.rgb...\n", argv[0]);
    return 2;
  }
  /* The library and the header it was built with must agree. */
  snprintf(version, sizeof(version), "%d.%d.%d", DVO_VERSION_MAJOR, DVO_VERSION_MINOR, DVO_VERSION_PATCH);
  printf("consumer: header %s, library %s\n", version, dvo_version_string());
  if (strcmp(version, dvo_version_string()) != 0) {
    printf("consumer: FAIL: header and library versions differ\n");
    return 1;
  }
  if ((s = dvo_model_open_file(argv[1], &model)) != DVO_OK) {
    printf("consumer: FAIL: open %s: %s: %s\n", argv[1], dvo_status_name(s), dvo_last_error());
    return 1;
  }
  dvo_model_get_info(model, &info);
  printf("consumer: model %s (%s) %dx%d, kernels %s\n", info.name, info.variant, info.width, info.height,
         info.kernels);
  per_frame = (size_t)info.width * (size_t)info.height + 6 + 16;
  expected = (float*)read_all(argv[2], &expected_size);
  if (!expected || expected_size < (size_t)frames * per_frame * sizeof(float)) {
    printf("consumer: FAIL: %s missing or short\n", argv[2]);
    return 1;
  }
  opt = dvo_session_default_options(); /* 2 threads, session-owned arena */
  opt.pose_symmetric = 0;              /* the paper's head: what the golden file holds */
  if ((s = dvo_session_create(model, &opt, &session)) != DVO_OK) {
    printf("consumer: FAIL: session: %s: %s\n", dvo_status_name(s), dvo_last_error());
    return 1;
  }
  for (i = 0; i < frames; ++i) {
    size_t size = 0;
    unsigned char* rgb = (unsigned char*)read_all(argv[3 + i], &size);
    const float* e = expected + (size_t)i * per_frame;
    dvo_image img;
    dvo_frame_result r;
    double depth_err, pose_err;
    if (!rgb || size != (size_t)info.width * (size_t)info.height * 3) {
      printf("consumer: FAIL: frame %s missing or of the wrong size\n", argv[3 + i]);
      return 1;
    }
    img.data = rgb;
    img.width = info.width;
    img.height = info.height;
    img.stride_bytes = 3 * info.width;
    if ((s = dvo_session_push_frame(session, &img, &r)) != DVO_OK) {
      printf("consumer: FAIL: frame %d: %s: %s\n", i, dvo_status_name(s), dvo_last_error());
      return 1;
    }
    /* The golden depth is packed (width floats a row): compare through depth_stride. */
    {
      double num = 0.0, den = 0.0;
      int y, x;
      for (y = 0; y < info.height; ++y)
        for (x = 0; x < info.width; ++x) {
          const double got = r.depth[(size_t)y * (size_t)r.depth_stride + (size_t)x];
          const double want = e[(size_t)y * (size_t)info.width + (size_t)x];
          num += (got - want) * (got - want);
          den += want * want;
        }
      depth_err = sqrt(num) / (den > 1e-60 ? sqrt(den) : 1e-30);
    }
    pose_err = i == 0 ? 0.0 : rel_l2(r.pose6, e + (size_t)info.width * (size_t)info.height, 6);
    printf("consumer: frame %d: depth rel L2 %.2e, pose6 rel L2 %.2e\n", i, depth_err, pose_err);
    if (!(depth_err <= BUDGET && pose_err <= BUDGET)) bad++;
    free(rgb);
  }
  dvo_session_destroy(session);
  dvo_model_close(model);
  free(expected);
  if (bad) {
    printf("consumer: FAIL: %d frame(s) outside the budget\n", bad);
    return 1;
  }
  printf("consumer: PASS (kernels %s)\n", info.kernels);
  return 0;
}
