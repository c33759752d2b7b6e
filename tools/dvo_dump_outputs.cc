// dvo_dump_outputs: runs raw RGB frames through a .dvo model as one stream and writes every frame's
// depth map and pose to a raw file, so that two builds (x86-64 and aarch64 under qemu:
// scripts/ci_arm.sh, docs/DEPLOYMENT.md "Same results on both architectures") can be compared
// number for number by tools/dvo_outputs.py compare.
//
//   dvo_dump_outputs MODEL.dvo FRAMES.bin OUT.bin [--threads N] [--kernels NAME] [--frames N]
//
// The C API only (no OpenCV, no Eigen): it builds in every configuration, cross builds included.
// The kernel family is the runtime's choice (DVO_KERNELS_AUTO: the best this CPU runs, or what the
// environment variable DVO_KERNELS names) unless --kernels pins one; it is printed and recorded.
//
// FRAMES.bin (written by tools/dvo_outputs.py frames), little-endian:
//   char magic[8] = "DVOFRM1\0"; uint32 width, height, count, pixel_format (0 = RGB8);
//   then count frames of height * width * 3 bytes, rows top to bottom, no padding.
// OUT.bin, little-endian, a 128-byte header:
//   char magic[8] = "DVOOUT1\0"; uint32 count, depth_width, depth_height, threads;
//   char kernels[16]; char model_name[64]; char arch[16]; 8 bytes of zeros;
//   then per frame: float32 pose[16] (T_prev_cur, row-major), float32 pose6[6], uint32 frame_index,
//   uint32 is_first_frame, float32 depth[depth_height * depth_width] (row-major, no padding).
// Exit status: 0 written, 1 a runtime call failed, 2 bad arguments or files (and --help).
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "dvo/dvo.h"

namespace {

constexpr char kFramesMagic[8] = {'D', 'V', 'O', 'F', 'R', 'M', '1', '\0'};
constexpr char kOutMagic[8] = {'D', 'V', 'O', 'O', 'U', 'T', '1', '\0'};

#if defined(__aarch64__)
constexpr const char* kArch = "aarch64";
#elif defined(__x86_64__)
constexpr const char* kArch = "x86_64";
#else
constexpr const char* kArch = "other";
#endif

uint32_t le32(const unsigned char* p) {
  return uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16 | uint32_t(p[3]) << 24;
}

void put32(std::vector<unsigned char>& out, size_t at, uint32_t v) {
  for (int i = 0; i < 4; ++i) out[at + i] = static_cast<unsigned char>(v >> (8 * i));
}

// A NUL-terminated string into a zeroed field of `cap` bytes (truncated to cap - 1).
void put_str(std::vector<unsigned char>& out, size_t at, const char* s, size_t cap) {
  std::memcpy(out.data() + at, s, strnlen(s, cap - 1));
}

bool write_all(std::FILE* f, const void* data, size_t n) { return std::fwrite(data, 1, n, f) == n; }

int usage() {
  std::fprintf(stderr,
               "usage: dvo_dump_outputs MODEL.dvo FRAMES.bin OUT.bin [--threads N] [--kernels NAME] [--frames N]\n"
               "  --threads N     session threads (default 2)\n"
               "  --kernels NAME  pin a family: reference, x86_avx2, x86_vnni, arm_neon, arm_dotprod\n"
               "                  (default auto: DVO_KERNELS, else the best this CPU runs)\n"
               "  --frames N      use the first N frames of FRAMES.bin (default all)\n");
  return 2;
}

bool parse_kernels(const char* s, dvo_kernels* k) {
  static const char* names[] = {"auto", "reference", "x86_avx2", "x86_vnni", "arm_neon", "arm_dotprod"};
  for (int i = 0; i < 6; ++i)
    if (std::strcmp(s, names[i]) == 0) {
      *k = static_cast<dvo_kernels>(i);
      return true;
    }
  return false;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<const char*> pos;
  int threads = 2;
  long max_frames = -1;
  dvo_kernels kernels = DVO_KERNELS_AUTO;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if ((a == "--threads" || a == "--kernels" || a == "--frames") && i + 1 >= argc) return usage();
    if (a == "--threads") {
      threads = std::atoi(argv[++i]);
      if (threads < 1) return usage();
    } else if (a == "--frames") {
      max_frames = std::atol(argv[++i]);
      if (max_frames < 1) return usage();
    } else if (a == "--kernels") {
      if (!parse_kernels(argv[++i], &kernels)) {
        std::fprintf(stderr, "dvo_dump_outputs: unknown kernel family '%s'\n", argv[i]);
        return usage();
      }
    } else if (a == "-h" || a == "--help") {
      return usage();  // exit 2, as dvo_run and dvo_eval do
    } else if (!a.empty() && a[0] == '-') {
      return usage();
    } else {
      pos.push_back(argv[i]);
    }
  }
  if (pos.size() != 3) return usage();

  // ---- frames ----
  std::FILE* ff = std::fopen(pos[1], "rb");
  if (!ff) {
    std::fprintf(stderr, "dvo_dump_outputs: cannot open %s\n", pos[1]);
    return 2;
  }
  unsigned char hdr[24];
  if (std::fread(hdr, 1, sizeof hdr, ff) != sizeof hdr || std::memcmp(hdr, kFramesMagic, 8) != 0) {
    std::fprintf(stderr, "dvo_dump_outputs: %s is not a frames file (magic DVOFRM1)\n", pos[1]);
    std::fclose(ff);
    return 2;
  }
  const uint32_t fw = le32(hdr + 8), fh = le32(hdr + 12), fcount = le32(hdr + 16), fmt = le32(hdr + 20);
  if (fw == 0 || fh == 0 || fw > 16384 || fh > 16384 || fcount == 0 || fmt != 0) {
    std::fprintf(stderr, "dvo_dump_outputs: %s: bad header (%ux%u, %u frames, format %u)\n", pos[1], fw, fh,
                 fcount, fmt);
    std::fclose(ff);
    return 2;
  }
  const uint32_t count = max_frames > 0 && uint32_t(max_frames) < fcount ? uint32_t(max_frames) : fcount;
  const size_t frame_bytes = size_t(fw) * fh * 3;
  std::vector<unsigned char> frames(frame_bytes * count);
  if (std::fread(frames.data(), 1, frames.size(), ff) != frames.size()) {
    std::fprintf(stderr, "dvo_dump_outputs: %s: truncated (%u frames of %ux%u expected)\n", pos[1], count, fw, fh);
    std::fclose(ff);
    return 2;
  }
  std::fclose(ff);

  // ---- model and session ----
  dvo_model_options mo = dvo_model_default_options();
  mo.kernels = kernels;
  dvo_model* model = nullptr;
  if (dvo_model_open_file_ex(pos[0], &mo, &model) != DVO_OK) {
    std::fprintf(stderr, "dvo_dump_outputs: %s: %s\n", pos[0], dvo_last_error());
    return 1;
  }
  dvo_model_info info;
  dvo_model_get_info(model, &info);
  dvo_session_options so = dvo_session_default_options();
  so.num_threads = threads;
  so.input_width = int(fw);
  so.input_height = int(fh);
  dvo_session* session = nullptr;
  if (dvo_session_create(model, &so, &session) != DVO_OK) {
    std::fprintf(stderr, "dvo_dump_outputs: session: %s\n", dvo_last_error());
    dvo_model_close(model);
    return 1;
  }
  std::printf("dvo_dump_outputs: arch %s, kernels %s, model %s (%dx%d), %u frames of %ux%u, %d threads\n", kArch,
              info.kernels, info.name, info.width, info.height, count, fw, fh, threads);

  std::FILE* out = std::fopen(pos[2], "wb");
  if (!out) {
    std::fprintf(stderr, "dvo_dump_outputs: cannot create %s\n", pos[2]);
    dvo_session_destroy(session);
    dvo_model_close(model);
    return 2;
  }
  int rc = 0;
  std::vector<float> depth;
  for (uint32_t t = 0; t < count && rc == 0; ++t) {
    dvo_image img;
    img.data = frames.data() + frame_bytes * t;
    img.width = int(fw);
    img.height = int(fh);
    img.stride_bytes = int(fw * 3);
    dvo_frame_result r;
    if (dvo_session_push_frame(session, &img, &r) != DVO_OK) {
      std::fprintf(stderr, "dvo_dump_outputs: frame %u: %s\n", t, dvo_last_error());
      rc = 1;
      break;
    }
    if (t == 0) {  // the header, once the depth map's size is known
      std::vector<unsigned char> h(128, 0);
      std::memcpy(h.data(), kOutMagic, 8);
      put32(h, 8, count);
      put32(h, 12, uint32_t(r.depth_width));
      put32(h, 16, uint32_t(r.depth_height));
      put32(h, 20, uint32_t(threads));
      put_str(h, 24, info.kernels, 16);
      put_str(h, 40, info.name, 64);
      put_str(h, 104, kArch, 16);
      if (!write_all(out, h.data(), h.size())) rc = 2;
    }
    depth.resize(size_t(r.depth_width) * r.depth_height);
    for (int y = 0; y < r.depth_height; ++y)
      std::memcpy(depth.data() + size_t(y) * r.depth_width, r.depth + size_t(y) * r.depth_stride,
                  sizeof(float) * r.depth_width);
    const uint32_t idx[2] = {uint32_t(r.frame_index), uint32_t(r.is_first_frame)};
    if (!write_all(out, r.pose, sizeof r.pose) || !write_all(out, r.pose6, sizeof r.pose6) ||
        !write_all(out, idx, sizeof idx) || !write_all(out, depth.data(), sizeof(float) * depth.size()))
      rc = 2;
  }
  if (std::fclose(out) != 0 && rc == 0) rc = 2;
  if (rc == 2) std::fprintf(stderr, "dvo_dump_outputs: cannot write %s\n", pos[2]);
  dvo_session_destroy(session);
  dvo_model_close(model);
  if (rc == 0) std::printf("dvo_dump_outputs: wrote %u frames to %s\n", count, pos[2]);
  return rc;
}
