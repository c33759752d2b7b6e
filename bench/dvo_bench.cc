// dvo_bench: latency of a .dvo model, per frame and per stage, with the FLOP count, this machine's
// measured arithmetic peak, the arena and resident memory (docs/PERFORMANCE.md).
//
//   dvo_bench --model M.dvo [--mode stream|pair] [--threads 2] [--warmup 2] [--frames 10]
//             [--input WxH] [--images DIR] [--kernels NAME] [--json FILE] [--no-peak] [--no-pin]
//             [--peak-seconds 0.2] [--serve] [--flops-only] [--quiet]
//
// --mode stream (the product): frames go through one session, one encoder pass each; a timed
//   iteration is one push_frame.
// --mode pair (what a pair model does): per timed iteration the session is reset and two frames
//   are pushed (prev, then cur), so both are encoded; the second is decoded against the first.
//   The first push also runs the decoder, depth and pose heads on prev against itself, which a pair
//   model does not: the GFLOP column counts what ran.
// --serve (for bench/peers/run.sh): after set-up and warm-up, prints one JSON line ("ready"), then
//   reads commands from stdin: "run N" times N iterations and prints one JSON line with every
//   sample; "peak" runs the peak probe again; "quit" (or EOF) exits. The harness alternates
//   runtimes between such commands.
// --flops-only: prints the FLOP count (JSON) of the model and exits (tests/python/test_bench_flops.py).
#include <sys/stat.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <dirent.h>
#include <fstream>
#include <iostream>
#include <optional>
#include <set>
#include <string>
#include <vector>

#ifdef DVO_BENCH_HAVE_OPENCV
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#endif

#include "bench_util.h"
#include "common/args.h"
#include "common/json.h"
#include "dvo/dvo.h"
#include "flops.h"
#include "peak_probe.h"

using namespace dvo_bench;
using dvo::tools::ArgParser;
using dvo::tools::Json;

namespace {

using Clock = std::chrono::steady_clock;

#define DVO_BENCH_TRY(expr)                \
  do {                                     \
    const dvo_status status_ = (expr);     \
    if (status_ != DVO_OK) return status_; \
  } while (0)

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

struct Args {
  std::string model, mode = "stream", images, kernels, json;
  int threads = 2, warmup = 2, frames = 10;
  int input_w = 0, input_h = 0;
  bool peak = true, pin = true, serve = false, flops_only = false, quiet = false, pose_refine = false,
       paper_pose = false;
  double peak_seconds = 0.2;
};

constexpr const char* kUsage =
    "usage: dvo_bench --model MODEL.dvo [--mode stream|pair] [--threads N] [--warmup N] [--frames N]\n"
    "                 [--input WxH] [--images DIR] [--kernels NAME] [--json FILE] [--no-peak]\n"
    "                 [--peak-seconds S] [--no-pin] [--serve] [--flops-only] [--pose-refine] [--paper-pose]\n"
    "                 [--quiet]\n"
    "  --mode stream   one push_frame per timed frame (encoder once per frame; default)\n"
    "  --mode pair     per timed pair: reset, push prev, push cur (both frames encoded)\n"
    "  --threads N     session threads (default 2); the caller and the workers are pinned one per CPU\n"
    "  --warmup N      untimed frames (pairs) first (default 2); --frames N timed ones (default 10)\n"
    "  --input WxH     feed frames of this size (the session resizes them); default the model's\n"
    "  --images DIR    frames from DIR (or DIR/rgb): .ppm, and .png/.jpg when built with OpenCV;\n"
    "                  default: synthetic frames\n"
    "  --kernels NAME  sets DVO_KERNELS=NAME before the model is opened (kernel dispatch)\n"
    "  --json FILE     also write every figure to FILE\n"
    "  --no-peak       skip the FMA/VNNI peak probe; --peak-seconds S per probe (default 0.2)\n"
    "  --serve         harness mode: JSON lines, commands 'run N' / 'quit' on stdin\n"
    "  --flops-only    print the model's FLOP count as JSON and exit\n"
    "  --pose-refine   the session's photometric pose refinement on (intrinsics: fx = fy = 0.714 x\n"
    "                  width, the principal point at the centre; the sample stream's 70-deg view)\n"
    "  --paper-pose    the paper's pose head alone (pose_symmetric = 0: one pose-head pass, not two)\n";

bool parse_size(const std::string& s, int* w, int* h) {
  const std::size_t x = s.find_first_of("xX");
  if (x == std::string::npos) return false;
  char* end = nullptr;
  const long a = std::strtol(s.c_str(), &end, 10);
  if (end != s.c_str() + x) return false;
  const long b = std::strtol(s.c_str() + x + 1, &end, 10);
  if (*end != '\0' || a <= 0 || b <= 0 || a > 1 << 15 || b > 1 << 15) return false;
  *w = int(a);
  *h = int(b);
  return true;
}

bool parse_int(const char* s, int lo, int* out) {
  char* end = nullptr;
  const long v = std::strtol(s, &end, 10);
  if (*end != '\0' || v < lo || v > 1 << 20) return false;
  *out = int(v);
  return true;
}

// A count flag: a whole number from `lo` to 2^20.
ArgParser::ValueParser count_flag(const char* flag, int lo, int* dst) {
  return [flag, lo, dst](const std::string& v, std::string* error) {
    if (parse_int(v.c_str(), lo, dst)) return true;
    *error = std::string("bad ") + flag + " " + v;
    return false;
  };
}

ArgParser bench_arguments(Args* a) {
  ArgParser p("dvo_bench", kUsage);
  p.text("--model", &a->model).text("--images", &a->images).text("--kernels", &a->kernels).text("--json", &a->json);
  p.value("--mode", [a](const std::string& v, std::string* error) {
    a->mode = v;
    if (v == "stream" || v == "pair") return true;
    *error = "--mode must be stream or pair, got " + v;
    return false;
  });
  p.value("--threads", count_flag("--threads", 1, &a->threads))
      .value("--warmup", count_flag("--warmup", 0, &a->warmup))
      .value("--frames", count_flag("--frames", 1, &a->frames));
  p.value("--input", [a](const std::string& v, std::string* error) {
    if (parse_size(v, &a->input_w, &a->input_h)) return true;
    *error = "--input expects WxH, got " + v;
    return false;
  });
  p.value("--peak-seconds", [a](const std::string& v, std::string* error) {
    a->peak_seconds = std::atof(v.c_str());
    if (a->peak_seconds > 0 && a->peak_seconds < 60) return true;
    *error = "bad --peak-seconds " + v;
    return false;
  });
  p.flag("--no-peak", &a->peak, false).flag("--no-pin", &a->pin, false).flag("--serve", &a->serve);
  p.flag("--flops-only", &a->flops_only).flag("--pose-refine", &a->pose_refine).flag("--quiet", &a->quiet);
  p.flag("--paper-pose", &a->paper_pose);
  return p;
}

// Empty: go on; otherwise the exit status, the usage printed (0 after --help, 2 for bad arguments).
std::optional<int> parse_args(int argc, char** argv, Args* a) {
  const ArgParser p = bench_arguments(a);
  const ArgParser::Result r = p.parse(argc, argv);
  if (r == ArgParser::Result::Ok && a->model.empty()) p.error("--model is required");
  if (r == ArgParser::Result::Ok && !a->model.empty()) return std::nullopt;
  p.print_usage();
  return r == ArgParser::Result::Help ? 0 : 2;
}

// ---- frames -------------------------------------------------------------------------------------
struct Frame {
  int w = 0, h = 0;
  std::vector<uint8_t> rgb;
};

// A smooth pattern that moves a few pixels per frame, plus hashed noise: texture everywhere.
std::vector<Frame> synthetic_frames(int w, int h, int count) {
  std::vector<Frame> frames(count);
  for (int f = 0; f < count; ++f) {
    Frame& fr = frames[f];
    fr.w = w;
    fr.h = h;
    fr.rgb.resize(std::size_t(w) * h * 3);
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        const double u = (x + 3.0 * f) / w, v = (y + 1.5 * f) / h;
        uint32_t n = uint32_t(x) * 73856093u ^ uint32_t(y) * 19349663u ^ uint32_t(f) * 83492791u;
        n ^= n >> 13;
        n *= 0x5bd1e995u;
        n ^= n >> 15;
        uint8_t* p = &fr.rgb[(std::size_t(y) * w + x) * 3];
        p[0] = uint8_t(std::clamp(128 + 90 * std::sin(6.2832 * 2 * u) + int(n & 31) - 16, 0.0, 255.0));
        p[1] = uint8_t(std::clamp(128 + 90 * std::cos(6.2832 * 3 * v) + int((n >> 5) & 31) - 16, 0.0, 255.0));
        p[2] = uint8_t(std::clamp(128 + 90 * std::sin(6.2832 * (u + v)) + int((n >> 10) & 31) - 16, 0.0, 255.0));
      }
    }
  }
  return frames;
}

// Binary PPM (P6, maxval 255).
bool read_ppm(const std::string& path, Frame* out) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return false;
  std::string magic;
  f >> magic;
  if (magic != "P6") return false;
  int vals[3], got = 0;
  while (got < 3 && f) {
    f >> std::ws;
    if (f.peek() == '#') {
      std::string skip;
      std::getline(f, skip);
      continue;
    }
    f >> vals[got++];
  }
  if (got < 3 || vals[0] <= 0 || vals[1] <= 0 || vals[2] != 255) return false;
  f.get();  // the single whitespace after maxval
  out->w = vals[0];
  out->h = vals[1];
  out->rgb.resize(std::size_t(out->w) * out->h * 3);
  f.read(reinterpret_cast<char*>(out->rgb.data()), std::streamsize(out->rgb.size()));
  return bool(f);
}

bool read_image(const std::string& path, Frame* out) {
  std::string ext = path.substr(path.find_last_of('.') + 1);
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  if (ext == "ppm") return read_ppm(path, out);
#ifdef DVO_BENCH_HAVE_OPENCV
  cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
  if (bgr.empty()) return false;
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  out->w = rgb.cols;
  out->h = rgb.rows;
  out->rgb.assign(rgb.data, rgb.data + std::size_t(rgb.cols) * rgb.rows * 3);
  return rgb.isContinuous();
#else
  return false;
#endif
}

bool load_images(std::string dir, int max_frames, std::vector<Frame>* frames, std::string* err) {
  struct stat st;
  const std::string sub = dir + "/rgb";
  if (stat(sub.c_str(), &st) == 0 && S_ISDIR(st.st_mode)) dir = sub;  // TUM layout
  DIR* d = opendir(dir.c_str());
  if (!d) {
    *err = "cannot open " + dir;
    return false;
  }
  std::vector<std::string> names;
  while (dirent* e = readdir(d)) {
    std::string n = e->d_name;
    const std::size_t dot = n.find_last_of('.');
    if (dot == std::string::npos) continue;
    std::string ext = n.substr(dot + 1);
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
    if (ext == "ppm" || ext == "png" || ext == "jpg" || ext == "jpeg" || ext == "bmp") names.push_back(n);
  }
  closedir(d);
  std::sort(names.begin(), names.end());
  for (const std::string& n : names) {
    if (int(frames->size()) >= max_frames) break;
    Frame f;
    if (!read_image(dir + "/" + n, &f)) {
#ifndef DVO_BENCH_HAVE_OPENCV
      if (n.substr(n.size() - 4) != ".ppm") {
        *err = n + ": this dvo_bench was built without OpenCV: only .ppm frames can be read";
        return false;
      }
#endif
      *err = "cannot read " + dir + "/" + n;
      return false;
    }
    if (!frames->empty() && (f.w != frames->front().w || f.h != frames->front().h)) {
      *err = n + ": frames of different sizes in " + dir;
      return false;
    }
    frames->push_back(std::move(f));
  }
  if (frames->empty()) {
    *err = "no images in " + dir;
    return false;
  }
  if (frames->size() < 2) frames->push_back(frames->front());
  return true;
}

// ---- timing -------------------------------------------------------------------------------------
constexpr int kStages = 6;
const char* const kStageKeys[kStages] = {"preprocess", "encoder", "decoder", "depth_head", "pose_head", "pose_refine"};
const char* const kStageNames[kStages] = {"preprocess", "patch embed + encoder", "decoder", "depth head",
                                          "pose head", "pose refinement"};

struct Samples {
  std::vector<double> total;             // ms per iteration (frame or pair)
  std::vector<double> stage[kStages];    // ms per iteration, summed over its pushes
  uint64_t encoder_runs = 0, pushes = 0;
  void clear() {
    total.clear();
    for (auto& s : stage) s.clear();
    encoder_runs = pushes = 0;
  }
};

struct Runner {
  dvo_session* session = nullptr;
  const std::vector<Frame>* frames = nullptr;
  bool pair = false;
  std::size_t next = 0;

  dvo_status push(double stage_ms[kStages]) {
    const Frame& f = (*frames)[next++ % frames->size()];
    const dvo_image img = {f.rgb.data(), f.w, f.h, 3 * f.w};
    dvo_frame_result r;
    const dvo_status s = dvo_session_push_frame(session, &img, &r);
    if (s != DVO_OK) return s;
    dvo_session_stats st;
    dvo_session_get_stats(session, &st);
    const double v[kStages] = {st.last_preprocess_ms, st.last_encoder_ms, st.last_decoder_ms,
                               st.last_depth_head_ms, st.last_pose_head_ms, st.last_pose_refine_ms};
    for (int k = 0; k < kStages; ++k) stage_ms[k] += v[k];
    return DVO_OK;
  }

  // One iteration: a frame (stream) or reset + prev + cur (pair). Appends to `out` if given.
  dvo_status iterate(Samples* out) {
    dvo_session_stats before;
    dvo_session_get_stats(session, &before);
    double stage_ms[kStages] = {0, 0, 0, 0, 0, 0};
    const auto t0 = Clock::now();
    if (pair) {
      dvo_session_reset(session);
      DVO_BENCH_TRY(push(stage_ms));
      DVO_BENCH_TRY(push(stage_ms));
    } else {
      DVO_BENCH_TRY(push(stage_ms));
    }
    const double total = ms_since(t0);
    if (out) {
      dvo_session_stats after;
      dvo_session_get_stats(session, &after);
      out->total.push_back(total);
      for (int k = 0; k < kStages; ++k) out->stage[k].push_back(stage_ms[k]);
      out->encoder_runs += after.encoder_runs - before.encoder_runs;
      out->pushes += after.frames - before.frames;
    }
    return DVO_OK;
  }
};

// ---- the report ---------------------------------------------------------------------------------
struct Setup {
  dvo_model_info info{};
  dvo_arena_info arena{};
  FrameFlops frame_flops, pair_peer_flops;
  double load_ms = 0, create_ms = 0;
  std::string pinning, cpu_model, kernels_requested, kernels_ran, loadavg_start;
  int input_w = 0, input_h = 0, threads = 0, cpus_allowed = 0;
  bool synthetic = true;
  PeakResult peak;
  bool have_peak = false;
  ResidentMemory mem_before_load, mem_after_load, mem_after_create;
};

double stage_flops(const FrameFlops& f, int stage) {
  switch (stage) {
    case 1: return f.encoder_stage();
    case 2: return f.decoder_stage();
    case 3: return f.depth_head;
    case 4: return f.pose_head;
    default: return 0;  // preprocess, pose refinement: not counted (no weights)
  }
}

// Exact counts (integers: every term is a product of integers).
void flops_json(Json& j, const char* key, const FrameFlops& f) {
  auto n = [](double v) { return (long long)std::llround(v); };
  j.begin_object(key);
  j.integer("total", n(f.total())).integer("patch_embed", n(f.patch_embed)).integer("encoder", n(f.encoder));
  j.integer("decoder_embed", n(f.decoder_embed)).integer("decoder", n(f.decoder));
  j.integer("depth_head", n(f.depth_head)).integer("pose_head", n(f.pose_head));
  j.end_object();
}

void info_json(Json& j, const Setup& s) {
  const dvo_model_info& m = s.info;
  j.begin_object("model");
  j.str("name", m.name).str("variant", m.variant).integer("width", m.width).integer("height", m.height);
  j.integer("patch_size", m.patch_size).integer("enc_dim", m.enc_dim).integer("enc_depth", m.enc_depth);
  j.integer("enc_heads", m.enc_heads).integer("enc_mlp_dim", m.enc_mlp_dim).integer("dec_dim", m.dec_dim);
  j.integer("dec_depth", m.dec_depth).integer("dec_heads", m.dec_heads).integer("dec_mlp_dim", m.dec_mlp_dim);
  j.integer("adapter_dim", m.adapter_dim).boolean("dpt", m.dpt != 0).boolean("rope", m.rope != 0);
  j.boolean("uses_decoder", model_uses_decoder(m));
  j.integer("weight_bytes", (long long)m.weight_bytes).integer("num_tensors", m.num_tensors);
  j.end_object();
  j.begin_object("flop_breakdown");  // analytic (flops.h), FLOP per stream frame / per pair-model pair
  flops_json(j, "stream_frame", s.frame_flops);
  flops_json(j, "peer_pair", s.pair_peer_flops);
  j.end_object();
}

void setup_json(Json& j, const Setup& s, const Args& a) {
  info_json(j, s);
  j.str("mode", a.mode).integer("threads", s.threads).str("pinning", s.pinning);
  j.begin_object("input");
  j.integer("width", s.input_w).integer("height", s.input_h).boolean("resized", s.input_w != s.info.width ||
                                                                                    s.input_h != s.info.height);
  j.str("frames", s.synthetic ? "synthetic" : a.images);
  j.end_object();
  j.begin_object("kernels").str("requested", s.kernels_requested).str("ran", s.kernels_ran);
  j.integer("layers_packed_at_load", s.info.layers_packed_at_load).integer("packed_bytes", (long long)s.info.packed_bytes);
  j.end_object();
  j.begin_object("arena");
  j.integer("arena_bytes", (long long)s.arena.arena_bytes).integer("lower_bound_bytes", (long long)s.arena.lower_bound_bytes);
  j.integer("persistent_bytes", (long long)s.arena.persistent_bytes).integer("num_buffers", s.arena.num_buffers);
  j.end_object();
  j.num("model_load_ms", s.load_ms).num("session_create_ms", s.create_ms);
  j.begin_object("machine").str("cpu", s.cpu_model).integer("cpus_allowed", s.cpus_allowed);
  j.str("loadavg_at_start", s.loadavg_start).str("loadavg_now", read_loadavg());
  if (s.have_peak) {
    j.begin_object("peak");
    j.num("fp32_gflops", s.peak.fp32_gflops).str("fp32_isa", s.peak.fp32_isa);
    j.num("int8_gops", s.peak.int8_gops).str("int8_isa", s.peak.int8_isa);
    j.integer("threads", s.peak.threads).num("seconds_each", s.peak.seconds_each);
    j.end_object();
  } else {
    j.null("peak");
  }
  j.end_object();
}

void memory_json(Json& j, const Setup& s, const std::string& model_path) {
  const ResidentMemory now = read_resident_memory();
  j.begin_object("memory");
  j.integer("vm_rss_kib", now.vm_rss_kib).integer("vm_hwm_kib", now.vm_hwm_kib);
  j.integer("vm_rss_before_load_kib", s.mem_before_load.vm_rss_kib);
  j.integer("vm_rss_after_load_kib", s.mem_after_load.vm_rss_kib);
  // The runtime's own footprint: the peak less what the process held before the model opened.
  j.integer("footprint_kib", now.vm_hwm_kib - s.mem_before_load.vm_rss_kib);
  // The open's transient peak: VmHWM right after the open, less the same baseline.
  j.integer("open_peak_kib", s.mem_after_load.vm_hwm_kib - s.mem_before_load.vm_rss_kib);
  const MemoryAccount acc = read_memory_account(model_path);
  j.begin_object("resident_kib", Json::Layout::OneLine).integer("model_file", acc.model_file_kib).integer("anonymous", acc.anonymous_kib);
  j.integer("thread_stacks", acc.thread_stacks_kib).integer("main_stack", acc.main_stack_kib);
  j.integer("other_files", acc.other_files_kib).end_object();
  j.integer("thread_stacks_found", acc.thread_stacks).integer("threads_not_located", acc.threads_not_located);
  j.integer("vm_rss_after_create_kib", s.mem_after_create.vm_rss_kib);
  j.end_object();
}

// Per-iteration FLOP count of what ran: a stream frame, or two of them in pair mode.
FrameFlops iteration_flops(const Setup& s, bool pair) {
  FrameFlops f = s.frame_flops;
  if (pair) {
    f.patch_embed *= 2, f.encoder *= 2, f.decoder_embed *= 2, f.decoder *= 2, f.depth_head *= 2, f.pose_head *= 2;
  }
  return f;
}

void results_json(Json& j, const Setup& s, const Samples& smp, bool pair) {
  const FrameFlops f = iteration_flops(s, pair);
  const Summary tot = summarize(smp.total);
  j.integer("iterations", (long long)smp.total.size()).integer("pushes", (long long)smp.pushes);
  j.integer("encoder_runs", (long long)smp.encoder_runs);
  summary_json(j, "latency_ms", tot);
  j.num("gflop", f.total() / 1e9);
  const double gflops = tot.median > 0 ? f.total() / 1e9 / (tot.median / 1e3) : 0;
  j.num("gflops_achieved", gflops);
  if (s.have_peak && s.peak.fp32_gflops > 0)
    j.num("fraction_of_fp32_peak", gflops / s.peak.fp32_gflops);
  else
    j.null("fraction_of_fp32_peak");
  j.begin_object("stages");
  double stage_sum_median = 0;
  for (int k = 0; k < kStages; ++k) {
    const Summary st = summarize(smp.stage[k]);
    stage_sum_median += st.median;
    j.begin_object(kStageKeys[k]);
    j.num("median", st.median).num("p10", st.p10).num("p90", st.p90).num("mean", st.mean);
    const double g = stage_flops(f, k) / 1e9;
    j.num("gflop", g);
    if (st.median > 0 && g > 0) {
      j.num("gflops_achieved", g / (st.median / 1e3));
    } else {
      j.null("gflops_achieved");
    }
    j.end_object();
  }
  j.end_object();
  j.num("other_ms_median", tot.median - stage_sum_median);
}

void samples_json(Json& j, const Samples& smp) {
  j.begin_object("samples");
  j.begin_array("latency_ms");
  for (double v : smp.total) j.num(v);
  j.end_array();
  j.begin_object("stages_ms");
  for (int k = 0; k < kStages; ++k) {
    j.begin_array(kStageKeys[k]);
    for (double v : smp.stage[k]) j.num(v);
    j.end_array();
  }
  j.end_object();
  j.end_object();
}

std::string mib(std::size_t bytes) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.2f MiB", double(bytes) / (1024.0 * 1024.0));
  return buf;
}

void print_table(const Setup& s, const Samples& smp, const Args& a) {
  const bool pair = a.mode == "pair";
  const FrameFlops f = iteration_flops(s, pair);
  const dvo_model_info& m = s.info;
  std::printf("dvo_bench: %s %s %dx%d (input %dx%d%s, %s frames), mode %s, %d thread%s, %s\n", m.name, m.variant,
              m.width, m.height, s.input_w, s.input_h,
              (s.input_w != m.width || s.input_h != m.height) ? ", resized by the session" : "",
              s.synthetic ? "synthetic" : "given", a.mode.c_str(), s.threads, s.threads == 1 ? "" : "s",
              s.pinning.c_str());
  std::printf("  kernels: requested %s, ran %s (%d layers packed at load, %s)\n", s.kernels_requested.c_str(),
              s.kernels_ran.c_str(), m.layers_packed_at_load, mib(m.packed_bytes).c_str());
  std::printf("  cpu: %s; load average at start %s, now %s\n", s.cpu_model.c_str(), s.loadavg_start.c_str(),
              read_loadavg().c_str());
  if (s.have_peak)
    std::printf("  peak (%d threads, %.2f s each): fp32 %.1f GFLOP/s (%s), int8 %.1f GOP/s (%s)\n", s.peak.threads,
                s.peak.seconds_each, s.peak.fp32_gflops, s.peak.fp32_isa.c_str(), s.peak.int8_gops,
                s.peak.int8_isa.c_str());
  const ResidentMemory mem = read_resident_memory();
  std::printf("  model load %.1f ms, session create %.1f ms; weights %s; arena %s (lower bound %s, persistent %s, "
              "%d buffers); VmRSS %.1f MiB, VmHWM %.1f MiB\n",
              s.load_ms, s.create_ms, mib(m.weight_bytes).c_str(), mib(s.arena.arena_bytes).c_str(),
              mib(s.arena.lower_bound_bytes).c_str(), mib(s.arena.persistent_bytes).c_str(), s.arena.num_buffers,
              mem.vm_rss_kib / 1024.0, mem.vm_hwm_kib / 1024.0);
  std::printf("  footprint %.1f MiB (VmHWM less the %.1f MiB resident before the model opened); the open's own "
              "peak %.1f MiB\n",
              (mem.vm_hwm_kib - s.mem_before_load.vm_rss_kib) / 1024.0, s.mem_before_load.vm_rss_kib / 1024.0,
              (s.mem_after_load.vm_hwm_kib - s.mem_before_load.vm_rss_kib) / 1024.0);
  const MemoryAccount acc = read_memory_account(a.model);
  std::printf("  resident now: model file %.1f MiB, anonymous %.1f MiB (packed weights %s and arena %s of it), "
              "thread stacks %.2f MiB (%d threads%s), main stack %.2f MiB, other files %.1f MiB\n",
              acc.model_file_kib / 1024.0, acc.anonymous_kib / 1024.0, mib(m.packed_bytes).c_str(),
              mib(s.arena.arena_bytes).c_str(), acc.thread_stacks_kib / 1024.0, acc.thread_stacks,
              acc.threads_not_located ? (", " + std::to_string(acc.threads_not_located) + " running, not located").c_str()
                                      : "",
              acc.main_stack_kib / 1024.0, acc.other_files_kib / 1024.0);
  std::printf("  %d timed %s after %d warm-up; encoder runs %llu, frames pushed %llu\n\n", int(smp.total.size()),
              pair ? "pairs" : "frames", a.warmup, (unsigned long long)smp.encoder_runs,
              (unsigned long long)smp.pushes);

  const double peak = s.have_peak ? s.peak.fp32_gflops : 0;
  std::printf("  %-28s %10s %10s %10s %9s %9s %8s\n", "stage", "median ms", "p10 ms", "p90 ms", "GFLOP", "GFLOP/s",
              "% peak");
  auto row = [&](const char* name, const Summary& st, double gflop) {
    std::printf("  %-28s %10.2f %10.2f %10.2f", name, st.median, st.p10, st.p90);
    if (gflop > 0 && st.median > 0) {
      const double rate = gflop / (st.median / 1e3);
      std::printf(" %9.2f %9.2f", gflop, rate);
      if (peak > 0)
        std::printf(" %7.2f%%", 100.0 * rate / peak);
      else
        std::printf(" %8s", "n/a");
    } else {
      std::printf(" %9s %9s %8s", gflop > 0 ? "" : "-", "-", "-");
    }
    std::printf("\n");
  };
  const Summary tot = summarize(smp.total);
  row(pair ? "pair (reset + 2 frames)" : "frame (push_frame)", tot, f.total() / 1e9);
  double stage_sum = 0;
  for (int k = 0; k < kStages; ++k) {
    const Summary st = summarize(smp.stage[k]);
    stage_sum += st.median;
    const std::string name = std::string("  ") + kStageNames[k];
    row(name.c_str(), st, stage_flops(f, k) / 1e9);
  }
  Summary other;
  other.median = tot.median - stage_sum;
  std::printf("  %-28s %10.2f\n", "  other (median difference)", other.median);
  if (!model_uses_decoder(m)) std::printf("  (DPT(E): no output needs the decoder; the session skips it)\n");
}

// Kernel family that executed (the runtime's run-time dispatch, DVO_KERNELS pins one).
std::string kernels_that_ran(const dvo_model_info& info) {
  const std::string k(info.kernels, strnlen(info.kernels, sizeof(info.kernels)));
  return k.empty() ? "unknown" : k;
}

int fail(const char* what, dvo_status s) {
  std::fprintf(stderr, "dvo_bench: %s: %s: %s\n", what, dvo_status_name(s), dvo_last_error());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  Args a;
  if (const std::optional<int> exit_status = parse_args(argc, argv, &a)) return *exit_status;
  Setup s;
  s.kernels_requested = a.kernels.empty() ? (std::getenv("DVO_KERNELS") ? std::getenv("DVO_KERNELS") : "default")
                                          : a.kernels;
  if (!a.kernels.empty()) setenv("DVO_KERNELS", a.kernels.c_str(), 1);  // before the model is opened
  s.cpu_model = cpu_model_name();
  s.loadavg_start = read_loadavg();

  // CPUs: the first `threads` this process may use. The caller is restricted to them before the
  // session exists, so the workers it creates inherit the set; then each thread gets one CPU.
  const std::vector<int> allowed = allowed_cpus();
  s.cpus_allowed = int(allowed.size());
  std::vector<int> cpus;
  for (int t = 0; t < a.threads && t < int(allowed.size()); ++t) cpus.push_back(allowed[t]);
  const int main_tid = current_tid();
  bool pin_ok = a.pin && !cpus.empty();
  if (pin_ok) pin_ok = restrict_thread(main_tid, cpus);

  dvo_model* model = nullptr;
  s.mem_before_load = read_resident_memory();
  auto t0 = Clock::now();
  dvo_status st = dvo_model_open_file(a.model.c_str(), &model);
  s.load_ms = ms_since(t0);
  if (st != DVO_OK) return fail("cannot open the model", st);
  s.mem_after_load = read_resident_memory();
  dvo_model_get_info(model, &s.info);
  s.kernels_ran = kernels_that_ran(s.info);
  s.frame_flops = stream_frame_flops(s.info);
  s.pair_peer_flops = peer_pair_flops(s.info);

  if (a.flops_only) {
    Json j;
    j.begin_object();
    info_json(j, s);
    j.end_object();
    if (!a.json.empty()) {
      std::ofstream(a.json) << j.text() << "\n";
    } else {
      std::printf("%s\n", j.text().c_str());
    }
    dvo_model_close(model);
    return 0;
  }

  std::vector<Frame> frames;
  if (!a.images.empty()) {
    std::string err;
    if (!load_images(a.images, 64, &frames, &err)) {
      std::fprintf(stderr, "dvo_bench: --images: %s\n", err.c_str());
      return 2;
    }
    s.synthetic = false;
    if (a.input_w && (a.input_w != frames[0].w || a.input_h != frames[0].h)) {
      std::fprintf(stderr, "dvo_bench: --input %dx%d but the images are %dx%d\n", a.input_w, a.input_h,
                   frames[0].w, frames[0].h);
      return 2;
    }
    s.input_w = frames[0].w;
    s.input_h = frames[0].h;
  } else {
    s.input_w = a.input_w ? a.input_w : s.info.width;
    s.input_h = a.input_h ? a.input_h : s.info.height;
    frames = synthetic_frames(s.input_w, s.input_h, 8);
  }

  if (a.peak) {
    s.peak = measure_peak(a.threads, a.peak_seconds, a.pin ? cpus : std::vector<int>{});
    s.have_peak = true;
  }

  dvo_session_options opt = dvo_session_default_options();
  opt.num_threads = a.threads;
  opt.pose_symmetric = a.paper_pose ? 0 : 1;
  if (a.pose_refine) {
    opt.pose_refine = 1;
    opt.fx = opt.fy = 0.714f * s.info.width;
    opt.cx = 0.5f * s.info.width - 0.5f;
    opt.cy = 0.5f * s.info.height - 0.5f;
  }
  if (s.input_w != s.info.width || s.input_h != s.info.height) {
    opt.input_width = s.input_w;
    opt.input_height = s.input_h;
  }
  st = dvo_session_arena_size(model, &opt, &s.arena);
  if (st != DVO_OK) return fail("dvo_session_arena_size", st);

  const std::vector<int> tids_before = thread_ids();
  dvo_session* session = nullptr;
  t0 = Clock::now();
  st = dvo_session_create(model, &opt, &session);
  s.create_ms = ms_since(t0);
  if (st != DVO_OK) return fail("dvo_session_create", st);
  s.mem_after_create = read_resident_memory();
  dvo_session_stats stats;
  dvo_session_get_stats(session, &stats);
  s.threads = stats.num_threads;

  // Pin: the caller to cpus[0], the session's workers (the threads that appeared) to the next CPUs.
  {
    const std::vector<int> after = thread_ids();
    std::vector<int> workers;
    const std::set<int> old(tids_before.begin(), tids_before.end());
    for (int t : after)
      if (!old.count(t)) workers.push_back(t);
    char buf[256];
    if (!a.pin) {
      s.pinning = "not pinned (--no-pin)";
    } else if (!pin_ok) {
      std::snprintf(buf, sizeof(buf), "not pinned (sched_setaffinity refused: %s)", std::strerror(errno));
      s.pinning = buf;
    } else {
      int pinned = pin_thread(main_tid, cpus[0]) ? 1 : 0;
      std::string where = "caller->cpu" + std::to_string(cpus[0]);
      for (std::size_t w = 0; w < workers.size(); ++w) {
        const int cpu = cpus[(w + 1) % cpus.size()];
        if (pin_thread(workers[w], cpu)) {
          ++pinned;
          where += ", worker" + std::to_string(w + 1) + "->cpu" + std::to_string(cpu);
        }
      }
      std::snprintf(buf, sizeof(buf), "pinned %d of %d threads: %s%s", pinned, int(workers.size()) + 1,
                    where.c_str(), a.threads > int(allowed.size()) ? " (more threads than CPUs)" : "");
      s.pinning = buf;
    }
  }

  Runner run;
  run.session = session;
  run.frames = &frames;
  run.pair = a.mode == "pair";
  for (int i = 0; i < a.warmup; ++i) {
    st = run.iterate(nullptr);
    if (st != DVO_OK) return fail("warm-up frame", st);
  }

  Samples smp;
  if (a.serve) {
    Json j(Json::Layout::OneLine);
    j.begin_object();
    j.str("event", "ready");
    setup_json(j, s, a);
    memory_json(j, s, a.model);
    j.end_object();
    std::printf("%s\n", j.text().c_str());
    std::fflush(stdout);
    std::string line;
    while (std::getline(std::cin, line)) {
      if (line == "quit") break;
      if (line == "peak") {  // the machine's state now (other load shows up here)
        const PeakResult pk = measure_peak(a.threads, a.peak_seconds, a.pin ? cpus : std::vector<int>{});
        Json r(Json::Layout::OneLine);
        r.begin_object().str("event", "peak");
        r.num("fp32_gflops", pk.fp32_gflops).str("fp32_isa", pk.fp32_isa);
        r.num("int8_gops", pk.int8_gops).str("int8_isa", pk.int8_isa).str("loadavg", read_loadavg());
        r.end_object();
        std::printf("%s\n", r.text().c_str());
        std::fflush(stdout);
        continue;
      }
      int n = 0;
      if (line.rfind("run ", 0) != 0 || !parse_int(line.c_str() + 4, 1, &n)) {
        Json e(Json::Layout::OneLine);
        e.begin_object().str("event", "error").str("message", "unknown command: " + line).end_object();
        std::printf("%s\n", e.text().c_str());
        std::fflush(stdout);
        continue;
      }
      smp.clear();
      for (int i = 0; i < n; ++i) {
        st = run.iterate(&smp);
        if (st != DVO_OK) return fail("frame", st);
      }
      Json r(Json::Layout::OneLine);
      r.begin_object();
      r.str("event", "samples");
      r.integer("encoder_runs", (long long)smp.encoder_runs).integer("pushes", (long long)smp.pushes);
      samples_json(r, smp);
      memory_json(r, s, a.model);
      r.end_object();
      std::printf("%s\n", r.text().c_str());
      std::fflush(stdout);
    }
  } else {
    for (int i = 0; i < a.frames; ++i) {
      st = run.iterate(&smp);
      if (st != DVO_OK) return fail("frame", st);
    }
    if (!a.quiet) print_table(s, smp, a);
    if (!a.json.empty()) {
      Json j;
      j.begin_object();
      j.str("tool", "dvo_bench").str("runtime_version", dvo_version_string()).str("model_path", a.model);
      setup_json(j, s, a);
      j.integer("warmup", a.warmup);
      results_json(j, s, smp, run.pair);
      memory_json(j, s, a.model);
      samples_json(j, smp);
      j.end_object();
      std::ofstream out(a.json);
      out << j.text() << "\n";
      if (!out) {
        std::fprintf(stderr, "dvo_bench: cannot write %s\n", a.json.c_str());
        return 1;
      }
    }
  }
  dvo_session_destroy(session);
  dvo_model_close(model);
  return 0;
}
