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

#include "common/args.h"
#include "common/session.h"
#include "dvo/dvo.h"

using namespace dvo::tools;

namespace {

constexpr const char* kProgram = "dvo_dump_outputs";
constexpr char kFramesMagic[8] = {'D', 'V', 'O', 'F', 'R', 'M', '1', '\0'};
constexpr char kOutMagic[8] = {'D', 'V', 'O', 'O', 'U', 'T', '1', '\0'};

#if defined(__aarch64__)
constexpr const char* kArch = "aarch64";
#elif defined(__x86_64__)
constexpr const char* kArch = "x86_64";
#else
constexpr const char* kArch = "other";
#endif

// Exit statuses (see the top of the file).
constexpr int kWritten = 0, kRuntimeFailed = 1, kBadInput = 2;

constexpr const char* kUsage =
    "usage: dvo_dump_outputs MODEL.dvo FRAMES.bin OUT.bin [--threads N] [--kernels NAME] [--frames N]\n"
    "  --threads N     session threads (default 2)\n"
    "  --kernels NAME  pin a family: reference, x86_avx2, x86_vnni, arm_neon, arm_dotprod, arm_i8mm\n"
    "                  (default auto: DVO_KERNELS, else the best this CPU runs)\n"
    "  --frames N      use the first N frames of FRAMES.bin (default all)\n";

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

bool parse_kernels(const char* s, dvo_kernels* k) {
  static const char* names[] = {"auto", "reference", "x86_avx2", "x86_vnni", "arm_neon", "arm_dotprod", "arm_i8mm"};
  for (int i = 0; i < 6; ++i)
    if (std::strcmp(s, names[i]) == 0) {
      *k = static_cast<dvo_kernels>(i);
      return true;
    }
  return false;
}

struct Options {
  std::string model, frames_file, out_file;
  int threads = 2;
  long max_frames = -1;
  dvo_kernels kernels = DVO_KERNELS_AUTO;
};

// False (the usage printed: exit 2, --help included, as dvo_run and dvo_eval do) for bad arguments.
bool parse_options(int argc, char** argv, Options* o) {
  std::vector<std::string> files;
  ArgParser p(kProgram, kUsage);
  p.value("--threads", [o](const std::string& v, std::string* error) {
    o->threads = std::atoi(v.c_str());
    if (o->threads >= 1) return true;
    *error = "--threads must be at least 1, got " + v;
    return false;
  });
  p.value("--frames", [o](const std::string& v, std::string* error) {
    o->max_frames = std::atol(v.c_str());
    if (o->max_frames >= 1) return true;
    *error = "--frames must be at least 1, got " + v;
    return false;
  });
  p.value("--kernels", [o](const std::string& v, std::string* error) {
    if (parse_kernels(v.c_str(), &o->kernels)) return true;
    *error = "unknown kernel family '" + v + "'";
    return false;
  });
  p.positionals(&files);
  if (p.parse(argc, argv) != ArgParser::Result::Ok || files.size() != 3) {
    p.print_usage();
    return false;
  }
  o->model = files[0];
  o->frames_file = files[1];
  o->out_file = files[2];
  return true;
}

struct Frames {
  uint32_t width = 0, height = 0, count = 0;
  std::vector<unsigned char> rgb;  // count frames, rows top to bottom, no padding
  size_t frame_bytes() const { return size_t(width) * height * 3; }
};

// FRAMES.bin, the first `max_frames` frames (all when < 1); false with the error printed.
bool read_frames(const std::string& path, long max_frames, Frames* out) {
  std::FILE* ff = std::fopen(path.c_str(), "rb");
  if (!ff) {
    std::fprintf(stderr, "%s: cannot open %s\n", kProgram, path.c_str());
    return false;
  }
  unsigned char hdr[24];
  if (std::fread(hdr, 1, sizeof hdr, ff) != sizeof hdr || std::memcmp(hdr, kFramesMagic, 8) != 0) {
    std::fprintf(stderr, "%s: %s is not a frames file (magic DVOFRM1)\n", kProgram, path.c_str());
    std::fclose(ff);
    return false;
  }
  const uint32_t fw = le32(hdr + 8), fh = le32(hdr + 12), fcount = le32(hdr + 16), fmt = le32(hdr + 20);
  if (fw == 0 || fh == 0 || fw > 16384 || fh > 16384 || fcount == 0 || fmt != 0) {
    std::fprintf(stderr, "%s: %s: bad header (%ux%u, %u frames, format %u)\n", kProgram, path.c_str(), fw, fh,
                 fcount, fmt);
    std::fclose(ff);
    return false;
  }
  out->width = fw;
  out->height = fh;
  out->count = max_frames > 0 && uint32_t(max_frames) < fcount ? uint32_t(max_frames) : fcount;
  out->rgb.resize(out->frame_bytes() * out->count);
  const bool complete = std::fread(out->rgb.data(), 1, out->rgb.size(), ff) == out->rgb.size();
  std::fclose(ff);
  if (!complete)
    std::fprintf(stderr, "%s: %s: truncated (%u frames of %ux%u expected)\n", kProgram, path.c_str(), out->count, fw,
                 fh);
  return complete;
}

// OUT.bin's 128-byte header, once the first frame has given the depth map's size.
bool write_header(std::FILE* out, uint32_t count, const dvo_frame_result& r, int threads, const dvo_model_info& info) {
  std::vector<unsigned char> h(128, 0);
  std::memcpy(h.data(), kOutMagic, 8);
  put32(h, 8, count);
  put32(h, 12, uint32_t(r.depth_width));
  put32(h, 16, uint32_t(r.depth_height));
  put32(h, 20, uint32_t(threads));
  put_str(h, 24, info.kernels, 16);
  put_str(h, 40, info.name, 64);
  put_str(h, 104, kArch, 16);
  return write_all(out, h.data(), h.size());
}

// One frame's record: pose, pose6, frame index, first-frame flag, the depth map without padding.
bool write_frame(std::FILE* out, const dvo_frame_result& r, std::vector<float>* depth) {
  depth->resize(size_t(r.depth_width) * r.depth_height);
  for (int y = 0; y < r.depth_height; ++y)
    std::memcpy(depth->data() + size_t(y) * r.depth_width, r.depth + size_t(y) * r.depth_stride,
                sizeof(float) * r.depth_width);
  const uint32_t idx[2] = {uint32_t(r.frame_index), uint32_t(r.is_first_frame)};
  return write_all(out, r.pose, sizeof r.pose) && write_all(out, r.pose6, sizeof r.pose6) &&
         write_all(out, idx, sizeof idx) && write_all(out, depth->data(), sizeof(float) * depth->size());
}

// Every frame through the session into `out`: kWritten, kRuntimeFailed or kBadInput (a write
// failed; the caller says so once the file is closed).
int dump_stream(const ModelSession& session, const Frames& frames, int threads, std::FILE* out) {
  std::vector<float> depth;
  for (uint32_t t = 0; t < frames.count; ++t) {
    dvo_image img;
    img.data = frames.rgb.data() + frames.frame_bytes() * t;
    img.width = int(frames.width);
    img.height = int(frames.height);
    img.stride_bytes = int(frames.width * 3);
    dvo_frame_result r;
    const std::string what = "frame " + std::to_string(t);
    if (!check_status(kProgram, dvo_session_push_frame(session.session(), &img, &r), what.c_str()))
      return kRuntimeFailed;
    if (t == 0 && !write_header(out, frames.count, r, threads, session.info())) return kBadInput;
    if (!write_frame(out, r, &depth)) return kBadInput;
  }
  return kWritten;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  if (!parse_options(argc, argv, &o)) return kBadInput;
  Frames frames;
  if (!read_frames(o.frames_file, o.max_frames, &frames)) return kBadInput;

  ModelSession session(kProgram);
  SessionSettings settings;
  settings.threads = o.threads;
  settings.input_width = int(frames.width);
  settings.input_height = int(frames.height);
  if (!session.open_model(o.model, o.kernels) || !session.start_session(settings)) return kRuntimeFailed;
  const dvo_model_info& info = session.info();
  std::printf("%s: arch %s, kernels %s, model %s (%dx%d), %u frames of %ux%u, %d threads\n", kProgram, kArch,
              info.kernels, info.name, info.width, info.height, frames.count, frames.width, frames.height, o.threads);

  std::FILE* out = std::fopen(o.out_file.c_str(), "wb");
  if (!out) {
    std::fprintf(stderr, "%s: cannot create %s\n", kProgram, o.out_file.c_str());
    return kBadInput;
  }
  int rc = dump_stream(session, frames, o.threads, out);
  if (std::fclose(out) != 0 && rc == kWritten) rc = kBadInput;
  if (rc == kBadInput) std::fprintf(stderr, "%s: cannot write %s\n", kProgram, o.out_file.c_str());
  if (rc == kWritten) std::printf("%s: wrote %u frames to %s\n", kProgram, frames.count, o.out_file.c_str());
  return rc;
}
