// dvo_run: streams an image folder, a TUM-style sequence, a video file or a camera through a .dvo
// model and writes, per frame, a 16-bit depth PNG (depth * 256, 0 = invalid, the KITTI convention)
// and a colour-mapped preview of inverse depth, plus the camera trajectory in TUM format. With
// --self-check (needs intrinsics) also the per-frame quality (self_check.txt) and the confidence
// maps; optionally a side-by-side preview video and a live window.
//
//   dvo_run --model M.dvo (--input DIR|rgb.txt-folder|VIDEO | --camera N) --out OUT [--threads 2]
//           [--max-frames N] [--intrinsics FILE | --fx F --fy F --cx C --cy C] [--self-check]
//           [--preview-video OUT.avi] [--show] [--quiet] [--skip-bad-frames]
//           [--cloud OUT.ply [--cloud-every N] [--cloud-voxel S] [--cloud-frames DIR]]
//
// Exit status: 0 every frame of the input ran; 1 an error (model, session, files); 2 bad
// arguments; 3 stopped before the end of the input at a frame that cannot be read or has another
// size than the first (the outputs of the frames before it are written; --skip-bad-frames goes on).
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#ifdef DVO_HAVE_HIGHGUI
#include <opencv2/highgui.hpp>
#endif

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "common/args.h"
#include "common/session.h"
#include "common/tum.h"
#include "dataset.h"
#include "dvo/dvo.h"
#include "point_cloud.h"
#include "trajectory.h"

namespace fs = std::filesystem;
using namespace dvo::tools;

namespace {

std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop = true; }

struct Args {
  std::string model, input, out, intrinsics, preview_video;
  int camera = -1;
  int threads = 2;
  long max_frames = -1;
  bool quiet = false, self_check = false, pose_refine = false, show = false, paper_pose = false;
  bool skip_bad_frames = false;
  std::string cloud, cloud_frames;  // --cloud OUT.ply, --cloud-frames DIR
  long cloud_every = 10;
  double cloud_voxel = 0;
  double fx = 0, fy = 0, cx = -1, cy = -1;
};

constexpr const char* kProgram = "dvo_run";
constexpr const char* kUsage =
    "usage: dvo_run --model MODEL.dvo (--input DIR|VIDEO | --camera N) --out OUT_DIR [--threads N]\n"
    "               [--max-frames N] [--quiet]\n"
    "               [--intrinsics FILE | --fx F --fy F --cx C --cy C] [--self-check] [--pose-refine]\n"
    "               [--paper-pose]\n"
    "               [--preview-video OUT.avi] [--show] [--skip-bad-frames]\n"
    "               [--cloud OUT.ply [--cloud-every N] [--cloud-voxel S] [--cloud-frames DIR]]\n"
    "  DIR: a folder of images (sorted by name: .png .jpg .jpeg .ppm .pgm .pnm .bmp .tif .tiff,\n"
    "      grey replicated to colour), or a TUM-style folder with rgb.txt\n"
    "  --camera N: OpenCV VideoCapture device N (Ctrl-C stops and writes the outputs)\n"
    "  --intrinsics FILE: one line 'fx fy cx cy width height' (pixels at width x height); the\n"
    "      flags give them at the input frames' resolution. Both are scaled to the model's.\n"
    "      A TUM-style folder's intrinsics.txt is used when neither is given.\n"
    "  --self-check: the run-time consistency check (needs intrinsics): quality per frame in\n"
    "      OUT/self_check.txt, confidence maps in OUT/confidence/\n"
    "  --pose-refine: photometric refinement of the pose head's pose on the frame's depth\n"
    "      (needs intrinsics; docs/API.md)\n"
    "  --paper-pose: the paper's pose head alone (pose_symmetric = 0; docs/API.md)\n"
    "  --preview-video: input | depth | self-check confidence side by side; MJPG for .avi\n"
    "      (what OpenCV's Debian build writes), mp4v for .mp4 where the build has it\n"
    "  --show: a live window (OpenCV highgui and a display needed; q or Esc stops)\n"
    "  --skip-bad-frames: a frame that cannot be read or has another size than the first is\n"
    "      skipped and reported; without it dvo_run stops there and exits 3\n"
    "  --cloud OUT.ply: the depth of every Nth frame (--cloud-every, default 10) back-projected\n"
    "      with the intrinsics (needed), moved into the world by the trajectory, coloured by the\n"
    "      image: one binary PLY; --cloud-voxel S keeps one point per S-sized voxel (depth units);\n"
    "      --cloud-frames DIR also writes each of those frames' points as DIR/NNNNNN.ply\n"
    "  exit status: 0 done, 1 error, 2 bad arguments, 3 stopped at a bad frame\n";

// False (the caller prints nothing more and exits 2) for bad arguments and --help.
bool parse_args(int argc, char** argv, Args* a) {
  ArgParser p(kProgram, kUsage);
  p.text("--model", &a->model).text("--input", &a->input).text("--out", &a->out);
  // atoi / atol without a check, as dvo_run has always read these two: the session refuses a
  // thread count it cannot run, and a --max-frames that is not a number reads as 0.
  p.value("--threads", [a](const std::string& v, std::string*) {
    a->threads = std::atoi(v.c_str());
    return true;
  });
  p.value("--max-frames", [a](const std::string& v, std::string*) {
    a->max_frames = std::atol(v.c_str());
    return true;
  });
  p.number("--camera", &a->camera).text("--intrinsics", &a->intrinsics);
  p.number("--fx", &a->fx).number("--fy", &a->fy).number("--cx", &a->cx).number("--cy", &a->cy);
  p.flag("--self-check", &a->self_check).flag("--pose-refine", &a->pose_refine).flag("--paper-pose", &a->paper_pose);
  p.text("--preview-video", &a->preview_video).flag("--show", &a->show).flag("--quiet", &a->quiet);
  p.flag("--skip-bad-frames", &a->skip_bad_frames);
  p.text("--cloud", &a->cloud).number("--cloud-every", &a->cloud_every).number("--cloud-voxel", &a->cloud_voxel);
  p.text("--cloud-frames", &a->cloud_frames);
  bool ok = p.parse(argc, argv) == ArgParser::Result::Ok;
  if (ok && !(a->cloud_every >= 1)) {
    p.error("--cloud-every must be at least 1");
    ok = false;
  } else if (ok && !(a->cloud_voxel >= 0)) {
    p.error("--cloud-voxel must be 0 (off) or positive");
    ok = false;
  } else if (ok && a->cloud.empty() && !a->cloud_frames.empty()) {
    p.error("--cloud-frames goes with --cloud");
    ok = false;
  }
  if (ok && (a->camera >= 0) == !a->input.empty()) {
    p.error("give exactly one of --input and --camera");
    ok = false;
  }
  ok = ok && !a->model.empty() && !a->out.empty();
  if (!ok) p.print_usage();
  return ok;
}

// A source of frames with timestamps: an image list, a video or a camera.
class FrameSource {
 public:
  bool open(const std::string& input) {
    if (fs::is_directory(input)) return open_folder(input);
    if (!fs::exists(input)) {
      std::fprintf(stderr, "dvo_run: '%s' does not exist\n", input.c_str());
      return false;
    }
    video_.open(input);
    if (!video_.isOpened()) {
      std::fprintf(stderr, "dvo_run: cannot open '%s' as a folder or a video\n", input.c_str());
      return false;
    }
    fps_ = video_.get(cv::CAP_PROP_FPS);
    if (!(fps_ > 0)) fps_ = 30.0;
    return true;
  }

  bool open_camera(int index) {
#ifdef __linux__
    // Checked first so that a machine without the device gets one clear line (OpenCV's V4L
    // backend would print its own warnings, then fail the same way).
    const std::string dev = "/dev/video" + std::to_string(index);
    if (!fs::exists(dev)) {
      std::fprintf(stderr, "dvo_run: no camera %d (%s does not exist)\n", index, dev.c_str());
      return false;
    }
#endif
    video_.open(index);
    if (!video_.isOpened()) {
      std::fprintf(stderr, "dvo_run: cannot open camera %d (busy, no permission, or not a capture device)\n", index);
      return false;
    }
    camera_ = true;
    start_ = std::chrono::steady_clock::now();
    fps_ = video_.get(cv::CAP_PROP_FPS);
    if (!(fps_ > 0)) fps_ = 30.0;
    return true;
  }

  bool next(cv::Mat* bgr, double* stamp) {
    if (video_.isOpened()) {
      if (!video_.read(*bgr) || bgr->empty()) return false;
      *stamp = camera_ ? std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count()
                       : double(index_) / fps_;
      ++index_;
      return true;
    }
    if (index_ >= files_.size()) return false;
    *bgr = cv::imread(files_[index_], cv::IMREAD_COLOR);
    *stamp = stamps_[index_];
    ++index_;
    if (bgr->empty()) {
      bad_ = "'" + files_[index_ - 1] + "' cannot be read (missing, truncated or not an image)";
      return false;
    }
    return true;
  }

  // Why the last next() returned false when it was not the end of the input ("" at the end);
  // the source can go on past it (the next call reads the frame after).
  const std::string& bad_frame() const { return bad_; }
  void clear_bad_frame() { bad_.clear(); }
  // The frame the last next() read, for messages: its file, or its index in a video.
  std::string last_name() const {
    if (!files_.empty() && index_ > 0) return "'" + files_[index_ - 1] + "'";
    return "frame " + std::to_string(long(index_) - 1);
  }

  // -1: unknown (a camera, or a video whose container does not say)
  long size() const {
    if (camera_) return -1;
    if (video_.isOpened()) {
      const long n = long(video_.get(cv::CAP_PROP_FRAME_COUNT));
      return n > 0 ? n : -1;
    }
    return long(files_.size());
  }
  double fps() const { return fps_; }
  const std::string& folder() const { return folder_; }

 private:
  bool open_folder(const fs::path& dir) {
    folder_ = dir.string();
    const fs::path list = dir / "rgb.txt";
    if (fs::exists(list)) {  // a TUM RGB-D layout: the frames and their timestamps
      TimedFiles listed;
      std::string error;
      if (!read_timed_file_list(list.string(), &listed, &error)) {
        std::fprintf(stderr, "dvo_run: %s\n", error.c_str());
        return false;
      }
      files_ = std::move(listed.files);
      stamps_ = std::move(listed.stamps);
    } else {  // images by name at 30 Hz
      files_ = list_images(dir);
      for (std::size_t i = 0; i < files_.size(); ++i) stamps_.push_back(double(i) / 30.0);
    }
    if (files_.empty()) {
      std::fprintf(stderr, "dvo_run: no images in '%s'\n", dir.c_str());
      return false;
    }
    return true;
  }

  cv::VideoCapture video_;
  bool camera_ = false;
  std::chrono::steady_clock::time_point start_;
  double fps_ = 30.0;
  std::string folder_;
  std::vector<std::string> files_;
  std::vector<double> stamps_;
  std::size_t index_ = 0;
  std::string bad_;
};

// Inverse depth stretched between its 2nd and 98th percentiles, MAGMA.
cv::Mat depth_colour(const dvo_frame_result& r) {
  const cv::Mat depth(r.depth_height, r.depth_width, CV_32F, const_cast<float*>(r.depth),
                      std::size_t(r.depth_stride) * sizeof(float));
  cv::Mat inv = 1.0f / depth;
  std::vector<float> v(inv.begin<float>(), inv.end<float>());
  std::nth_element(v.begin(), v.begin() + v.size() / 50, v.end());
  const float lo = v[v.size() / 50];
  std::nth_element(v.begin(), v.begin() + v.size() * 49 / 50, v.end());
  const float hi = std::max(v[v.size() * 49 / 50], lo + 1e-6f);
  cv::Mat grey, colour;
  inv.convertTo(grey, CV_8U, 255.0 / (hi - lo), -255.0 * lo / (hi - lo));
  cv::applyColorMap(grey, colour, cv::COLORMAP_MAGMA);
  return colour;
}

cv::Mat confidence_map(const dvo_frame_result& r) {
  return cv::Mat(r.depth_height, r.depth_width, CV_32F, const_cast<float*>(r.confidence),
                 std::size_t(r.depth_stride) * sizeof(float));
}

void write_outputs(const fs::path& out, long index, const dvo_frame_result& r, const cv::Mat& colour) {
  const cv::Mat depth(r.depth_height, r.depth_width, CV_32F, const_cast<float*>(r.depth),
                      std::size_t(r.depth_stride) * sizeof(float));
  cv::Mat depth16;
  depth.convertTo(depth16, CV_16U, 256.0);
  char name[32];
  std::snprintf(name, sizeof(name), "%06ld.png", index);
  cv::imwrite((out / "depth" / name).string(), depth16);
  cv::imwrite((out / "preview" / name).string(), colour);
  if (r.confidence) {
    cv::Mat c8;
    confidence_map(r).convertTo(c8, CV_8U, 255.0);
    cv::imwrite((out / "confidence" / name).string(), c8);
  }
}

// input | depth | self-check confidence, each at the model's resolution, with labels.
cv::Mat side_by_side(const cv::Mat& frame, const dvo_frame_result& r, const cv::Mat& colour) {
  const int w = r.depth_width, h = r.depth_height;
  cv::Mat input, conf;
  cv::resize(frame, input, cv::Size(w, h), 0, 0, cv::INTER_AREA);
  if (r.confidence) {
    cv::Mat c8;
    confidence_map(r).convertTo(c8, CV_8U, 255.0);
    cv::applyColorMap(c8, conf, cv::COLORMAP_VIRIDIS);
  } else {
    conf = cv::Mat(h, w, CV_8UC3, cv::Scalar(60, 60, 60));
    cv::putText(conf, "self-check off", cv::Point(6, h / 2), cv::FONT_HERSHEY_SIMPLEX, 0.4, cv::Scalar(220, 220, 220),
                1, cv::LINE_AA);
  }
  cv::Mat row;
  cv::hconcat(std::vector<cv::Mat>{input, colour, conf}, row);
  const double font = std::max(0.35, h / 320.0);
  char q[64];
  if (r.confidence && r.quality >= 0)
    std::snprintf(q, sizeof(q), "confidence  q=%.2f", r.quality);
  else
    std::snprintf(q, sizeof(q), "confidence");
  const char* labels[3] = {"input", "depth", q};
  for (int k = 0; k < 3; ++k) {
    const cv::Point at(k * w + 4, static_cast<int>(14 * font / 0.35));
    cv::putText(row, labels[k], at, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
    cv::putText(row, labels[k], at, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
  }
  return row;
}

// Four-character code by extension: MJPG (.avi, and anything else), mp4v (.mp4, .m4v).
int fourcc_for(const std::string& path, std::string* name) {
  std::string ext = fs::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), ::tolower);
  if (ext == ".mp4" || ext == ".m4v") {
    *name = "mp4v";
    return cv::VideoWriter::fourcc('m', 'p', '4', 'v');
  }
  *name = "MJPG";
  return cv::VideoWriter::fourcc('M', 'J', 'P', 'G');
}

class Progress {
 public:
  Progress(bool enabled, long total) : enabled_(enabled), tty_(isatty(fileno(stderr))), total_(total) {
    start_ = std::chrono::steady_clock::now();
  }
  void update(long count, double latency_ms, double mean_ms, float quality) {
    if (!enabled_) return;
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
    const double fps = wall > 0 ? count / wall : 0;
    char q[32] = "";
    if (quality >= 0) std::snprintf(q, sizeof(q), "  quality %.2f", quality);
    if (tty_) {
      std::string bar;
      if (total_ > 0) {
        const int width = 24, done = static_cast<int>(width * std::min(1.0, double(count) / total_));
        bar = "[" + std::string(done, '#') + std::string(width - done, '-') + "] ";
        std::fprintf(stderr, "\r%s%ld/%ld %3.0f%%  %.1f fps  latency %.1f ms (mean %.1f)%s   ", bar.c_str(), count,
                     total_, 100.0 * count / total_, fps, latency_ms, mean_ms, q);
      } else {
        std::fprintf(stderr, "\rframe %ld  %.1f fps  latency %.1f ms (mean %.1f)%s   ", count, fps, latency_ms, mean_ms,
                     q);
      }
      dirty_ = true;
    } else {
      // Not a terminal: one line now and then, not a carriage-return stream.
      const long every = total_ > 0 ? std::max(1L, total_ / 10) : 30;
      if (count % every == 0 || count == total_)
        std::fprintf(stderr, "dvo_run: frame %ld%s  %.1f fps  latency %.1f ms (mean %.1f)%s\n", count,
                     total_ > 0 ? ("/" + std::to_string(total_)).c_str() : "", fps, latency_ms, mean_ms, q);
    }
  }
  void finish() {
    if (enabled_ && dirty_) std::fprintf(stderr, "\n");
  }

 private:
  bool enabled_, tty_;
  long total_;
  bool dirty_ = false;
  std::chrono::steady_clock::time_point start_;
};

#ifdef DVO_HAVE_HIGHGUI
// Some highgui backends (Qt) abort the process when the display cannot be reached: try a window
// in a child process first, so that a missing display is a clean error here.
bool window_probe() {
  std::fflush(nullptr);
  const pid_t pid = fork();
  if (pid < 0) return false;
  if (pid == 0) {
    const int devnull = open("/dev/null", O_WRONLY);
    if (devnull >= 0) {
      dup2(devnull, STDERR_FILENO);
      dup2(devnull, STDOUT_FILENO);
    }
    try {
      cv::namedWindow("dvo_run probe", cv::WINDOW_AUTOSIZE);
      cv::destroyAllWindows();
    } catch (...) {
      _exit(1);
    }
    _exit(0);
  }
  int status = 0;
  if (waitpid(pid, &status, 0) != pid) return false;
  return WIFEXITED(status) && WEXITSTATUS(status) == 0;
}
#endif

// --show needs OpenCV highgui and a display a window opens on; false with the reason printed.
bool can_show(const Args& args) {
  if (!args.show) return true;
#ifndef DVO_HAVE_HIGHGUI
  std::fprintf(stderr, "dvo_run: --show needs OpenCV highgui, which this build does not have\n");
  return false;
#else
  if (!std::getenv("DISPLAY") && !std::getenv("WAYLAND_DISPLAY")) {
    std::fprintf(stderr, "dvo_run: --show needs a display (DISPLAY / WAYLAND_DISPLAY is not set)\n");
    return false;
  }
  if (!window_probe()) {
    const char* d = std::getenv("DISPLAY");
    std::fprintf(stderr, "dvo_run: --show: OpenCV highgui cannot open a window on display '%s'\n", d ? d : "");
    return false;
  }
  return true;
#endif
}

bool create_output_folders(const Args& args) {
  const fs::path out(args.out);
  std::error_code ec;
  fs::create_directories(out / "depth", ec);
  if (!ec) fs::create_directories(out / "preview", ec);
  if (!ec && args.self_check) fs::create_directories(out / "confidence", ec);
  if (ec) {
    std::fprintf(stderr, "dvo_run: cannot create '%s': %s\n", args.out.c_str(), ec.message().c_str());
    return false;
  }
  return true;
}

// The camera: --intrinsics, else the flags (at the input resolution), else a TUM-style folder's
// intrinsics.txt, else none (fine unless the self-check or the pose refinement asks for them).
// *from says where they came from; false with the error printed.
bool find_intrinsics(const Args& args, const FrameSource& source, const cv::Mat& frame, Intrinsics* k,
                     std::string* from) {
  const fs::path local = source.folder().empty() ? fs::path() : fs::path(source.folder()) / "intrinsics.txt";
  std::string file, error;
  if (!args.intrinsics.empty()) {
    file = args.intrinsics;
  } else if (args.fx > 0 || args.fy > 0) {
    if (!(args.fx > 0) || !(args.fy > 0)) {
      std::fprintf(stderr, "dvo_run: --fx and --fy must both be given and positive\n");
      return false;
    }
    *k = {args.fx, args.fy, args.cx >= 0 ? args.cx : 0.5 * frame.cols - 0.5,
          args.cy >= 0 ? args.cy : 0.5 * frame.rows - 0.5, frame.cols, frame.rows};
    *from = "--fx/--fy/--cx/--cy";
    return true;
  } else if (!local.empty() && fs::exists(local)) {
    file = local.string();
  }
  if (file.empty()) return true;
  if (!read_intrinsics_file(file, k, &error, from)) {
    std::fprintf(stderr, "dvo_run: %s\n", error.c_str());
    return false;
  }
  return true;
}

bool start_session(const Args& args, const cv::Mat& frame, const Intrinsics& k, const std::string& k_from,
                   ModelSession* session) {
  SessionSettings s;
  s.threads = args.threads;
  s.input_width = frame.cols;
  s.input_height = frame.rows;
  s.pixel_format = DVO_PIXEL_BGR8;  // OpenCV's order; the session swaps channels itself
  s.self_check = args.self_check;
  s.pose_refine = args.pose_refine;
  s.pose_symmetric = !args.paper_pose;
  s.intrinsics = k;
  s.intrinsics_source = k_from;
  s.intrinsics_hint =
      ": --intrinsics FILE ('fx fy cx cy width height') or --fx --fy [--cx --cy] at the input resolution";
  return session->start_session(s);
}

void print_session(const Args& args, const ModelSession& session, const cv::Mat& frame, const std::string& k_from) {
  const dvo_model_info& info = session.info();
  const dvo_session_options& o = session.options();
  std::fprintf(stderr,
               "dvo_run: model %s (%s) %dx%d, frames %dx%d, %d threads, arena %.2f MiB (lower bound %.2f MiB)\n",
               info.name, info.variant, info.width, info.height, frame.cols, frame.rows, o.num_threads,
               session.arena().arena_bytes / 1048576.0, session.arena().lower_bound_bytes / 1048576.0);
  if (!args.self_check && !args.pose_refine) return;
  const char* what = args.self_check ? (args.pose_refine ? "self-check and pose refinement" : "self-check")
                                     : "pose refinement";
  std::fprintf(stderr, "dvo_run: %s on, intrinsics from %s: fx %.2f fy %.2f cx %.2f cy %.2f at %dx%d\n", what,
               k_from.c_str(), o.fx, o.fy, o.cx, o.cy, info.width, info.height);
}

// Where a frame goes besides depth/ and preview/: the preview video, the live window and
// self_check.txt (with the mean quality it reports at the end).
class FrameSinks {
 public:
  ~FrameSinks() { close(); }

  bool open(const Args& args, const dvo_model_info& info, double source_fps) {
    show_ = args.show;
    return open_video(args.preview_video, info, source_fps > 0 ? source_fps : 30.0) && open_window() &&
           (!args.self_check || open_quality_file(fs::path(args.out) / "self_check.txt"));
  }

  // Sets g_stop when q or Esc is pressed in the window.
  void write(long index, double stamp, const cv::Mat& frame, const dvo_frame_result& r, const cv::Mat& colour) {
    if (quality_file_) {
      std::fprintf(quality_file_, "%ld %.6f %.6f\n", index, stamp, r.quality);
      if (r.quality >= 0) {
        quality_sum_ += r.quality;
        ++quality_frames_;
      }
    }
    if (!video_.isOpened() && !show_) return;
    const cv::Mat panel = side_by_side(frame, r, colour);
    if (video_.isOpened()) video_.write(panel);
#ifdef DVO_HAVE_HIGHGUI
    if (show_) {
      cv::imshow(kWindow, panel);
      const int key = cv::waitKey(1);
      if (key == 'q' || key == 27) g_stop = true;
    }
#endif
  }

  void close() {
    if (quality_file_) std::fclose(quality_file_);
    quality_file_ = nullptr;
    video_.release();
  }

  long quality_frames() const { return quality_frames_; }
  double mean_quality() const { return quality_frames_ ? quality_sum_ / quality_frames_ : -1.0; }

 private:
  static constexpr const char* kWindow = "dvo_run";

  bool open_video(const std::string& path, const dvo_model_info& info, double fps) {
    if (path.empty()) return true;
    std::string codec;
    const int fourcc = fourcc_for(path, &codec);
    video_.open(path, fourcc, fps, cv::Size(3 * info.width, info.height));
    if (video_.isOpened()) return true;
    std::fprintf(stderr,
                 "dvo_run: cannot write the preview video '%s' with codec %s (OpenCV's Debian build writes MJPG in "
                 ".avi: try --preview-video out.avi)\n",
                 path.c_str(), codec.c_str());
    return false;
  }

  bool open_window() {
#ifdef DVO_HAVE_HIGHGUI
    if (!show_) return true;
    try {
      cv::namedWindow(kWindow, cv::WINDOW_AUTOSIZE);
    } catch (const cv::Exception& e) {
      std::fprintf(stderr, "dvo_run: --show: cannot open a window: %s\n", e.what());
      return false;
    }
#endif
    return true;
  }

  bool open_quality_file(const fs::path& path) {
    quality_file_ = std::fopen(path.c_str(), "w");
    if (!quality_file_) {
      std::fprintf(stderr, "dvo_run: cannot write %s\n", path.c_str());
      return false;
    }
    std::fprintf(quality_file_, "# frame timestamp quality (-1: first frame, nothing to check against)\n");
    return true;
  }

  bool show_ = false;
  cv::VideoWriter video_;
  FILE* quality_file_ = nullptr;
  double quality_sum_ = 0;
  long quality_frames_ = 0;
};

// The intrinsics at the model's resolution for --cloud (needed even without the self-check and
// the refinement), checked as the session's are.
bool cloud_intrinsics(const Intrinsics& given, const std::string& from, const cv::Mat& frame, const dvo_model_info& info,
                      Intrinsics* out) {
  if (!given.valid()) {
    std::fprintf(stderr, "dvo_run: --cloud needs the camera intrinsics: --intrinsics FILE or --fx --fy [--cx --cy], "
                 "or intrinsics.txt in the input folder\n");
    return false;
  }
  std::string error;
  if (intrinsics_for_model(given, frame.cols, frame.rows, info.width, info.height, from, out, &error)) return true;
  std::fprintf(stderr, "dvo_run: %s\n", error.c_str());
  return false;
}

// --cloud: every Nth frame's points into one cloud (and --cloud-frames' per-frame files), written
// at the end. The colours are the frame resized to the model's resolution as the session resizes it.
class CloudSink {
 public:
  bool open(const Args& args, const Intrinsics& model_k) {
    if (args.cloud.empty()) return true;
    every_ = args.cloud_every;
    k_ = model_k;
    cloud_ = PointCloud(args.cloud_voxel);
    frames_dir_ = args.cloud_frames;
    std::error_code ec;
    if (!frames_dir_.empty() && !fs::create_directories(frames_dir_, ec) && ec) {
      std::fprintf(stderr, "dvo_run: cannot create %s: %s\n", frames_dir_.c_str(), ec.message().c_str());
      return false;
    }
    on_ = true;
    return true;
  }

  bool add(long index, const cv::Mat& frame, const dvo_frame_result& r, const Mat4& world_from_camera) {
    if (!on_ || index % every_ != 0) return true;
    const cv::Mat depth(r.depth_height, r.depth_width, CV_32F, const_cast<float*>(r.depth),
                        std::size_t(r.depth_stride) * sizeof(float));
    cv::Mat colour;
    cv::resize(frame, colour, depth.size(), 0, 0, cv::INTER_LINEAR);
    const std::vector<CloudPoint> points = back_project(depth, colour, k_, world_from_camera);
    cloud_.add(points);
    ++frames_;
    if (frames_dir_.empty()) return true;
    char name[32];
    std::snprintf(name, sizeof(name), "%06ld.ply", index);
    std::string error;
    if (write_ply((fs::path(frames_dir_) / name).string(), points, "dvo_run frame " + std::to_string(index), &error))
      return true;
    std::fprintf(stderr, "dvo_run: %s\n", error.c_str());
    return false;
  }

  bool finish(const Args& args) const {
    if (!on_) return true;
    std::string error;
    if (!write_ply(args.cloud, cloud_.points(), "dvo_run " + std::to_string(frames_) + " frames", &error)) {
      std::fprintf(stderr, "dvo_run: %s\n", error.c_str());
      return false;
    }
    std::printf("dvo_run: point cloud %s: %zu points from %ld frames (every %ld%s)\n", args.cloud.c_str(),
                cloud_.size(), frames_, every_, args.cloud_voxel > 0 ? ", voxel-merged" : "");
    return true;
  }

 private:
  bool on_ = false;
  long every_ = 10, frames_ = 0;
  Intrinsics k_;
  PointCloud cloud_;
  std::string frames_dir_;
};

struct StreamTotals {
  long frames = 0;
  double total_ms = 0;
  long read = 0;                     // frames taken from the source, bad ones included
  std::vector<std::string> skipped;  // with --skip-bad-frames: each skipped frame and why
  std::string stopped_at;            // without it: the bad frame the run stopped at, and why
};

// A frame the stream cannot take (unreadable, or another size than the first): skipped and
// recorded with --skip-bad-frames, else the run stops there. True when the run goes on.
bool on_bad_frame(const Args& args, const std::string& what, StreamTotals* totals) {
  if (!args.skip_bad_frames) {
    totals->stopped_at = what;
    return false;
  }
  if (!args.quiet) std::fprintf(stderr, "dvo_run: skipping %s\n", what.c_str());
  totals->skipped.push_back(what);
  return true;
}

// The next frame the stream can take into `frame`; false at the end of the input, at Ctrl-C, or
// at a bad frame without --skip-bad-frames. width x height: the stream's frame size, 0 x 0 for
// the first frame (any size).
bool next_good_frame(const Args& args, FrameSource& source, int width, int height, cv::Mat* frame, double* stamp,
                     StreamTotals* totals) {
  while (!g_stop) {
    if (!source.next(frame, stamp)) {
      if (source.bad_frame().empty()) return false;  // the end
      ++totals->read;
      const std::string what = source.bad_frame();
      source.clear_bad_frame();
      if (!on_bad_frame(args, what, totals)) return false;
      continue;
    }
    ++totals->read;
    if (width == 0 || (frame->cols == width && frame->rows == height)) return true;
    const std::string what = source.last_name() + " is " + std::to_string(frame->cols) + "x" +
                             std::to_string(frame->rows) + ", the stream started at " + std::to_string(width) + "x" +
                             std::to_string(height);
    if (!on_bad_frame(args, what, totals)) return false;
  }
  return false;
}

// From the first frame on, every frame through the session until the input ends, --max-frames,
// a bad frame (without --skip-bad-frames), Ctrl-C or q / Esc. False when the runtime fails.
bool run_stream(const Args& args, FrameSource& source, cv::Mat frame, double stamp, const ModelSession& session,
                FrameSinks& sinks, CloudSink& cloud, Trajectory* trajectory, StreamTotals* totals) {
  const long size = source.size();
  const long total = args.max_frames >= 0 ? (size >= 0 ? std::min(args.max_frames, size) : args.max_frames) : size;
  const dvo_session_options& o = session.options();
  Progress progress(!args.quiet, total);
  do {
    if (args.max_frames >= 0 && totals->frames >= args.max_frames) break;
    if (g_stop) break;
    if (!frame.isContinuous()) frame = frame.clone();
    const dvo_image image{frame.data, frame.cols, frame.rows, static_cast<int>(frame.step[0])};
    dvo_frame_result result;
    const auto t0 = std::chrono::steady_clock::now();
    if (!check_status(kProgram, dvo_session_push_frame(session.session(), &image, &result), "push_frame")) return false;
    const double ms_taken = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    totals->total_ms += ms_taken;
    trajectory->push(stamp, result.pose);
    const cv::Mat colour = depth_colour(result);
    write_outputs(args.out, totals->frames, result, colour);
    sinks.write(totals->frames, stamp, frame, result, colour);
    if (!cloud.add(totals->frames, frame, result, trajectory->poses().back())) return false;
    ++totals->frames;
    progress.update(totals->frames, ms_taken, totals->total_ms / totals->frames, result.quality);
  } while (!g_stop && !(args.max_frames >= 0 && totals->frames >= args.max_frames) &&
           next_good_frame(args, source, o.input_width, o.input_height, &frame, &stamp, totals));
  progress.finish();
  return true;
}

// The trajectory and the closing lines on stdout; the exit status.
int finish(const Args& args, const Trajectory& trajectory, const StreamTotals& t, const FrameSinks& sinks) {
  const std::string traj = (fs::path(args.out) / "trajectory.txt").string();
  if (!trajectory.write_tum(traj)) {
    std::fprintf(stderr, "dvo_run: cannot write %s\n", traj.c_str());
    return 1;
  }
  std::printf("dvo_run: %ld frames, mean %.2f ms/frame (%.1f fps); depth PNGs (x256) in %s/depth, previews in "
              "%s/preview, trajectory %s\n",
              t.frames, t.total_ms / std::max(1L, t.frames), 1000.0 * t.frames / std::max(1e-9, t.total_ms),
              args.out.c_str(), args.out.c_str(), traj.c_str());
  if (args.self_check)
    std::printf("dvo_run: self-check mean quality %.4f over %ld frames (%s/self_check.txt, %s/confidence)\n",
                sinks.mean_quality(), sinks.quality_frames(), args.out.c_str(), args.out.c_str());
  if (!args.preview_video.empty()) std::printf("dvo_run: preview video %s\n", args.preview_video.c_str());
  if (!t.skipped.empty()) {
    std::printf("dvo_run: skipped %zu bad frame(s) (--skip-bad-frames):\n", t.skipped.size());
    for (const std::string& s : t.skipped) std::printf("  %s\n", s.c_str());
  }
  if (!t.stopped_at.empty()) {
    std::fprintf(stderr,
                 "dvo_run: stopped at input frame %ld: %s; wrote the %ld frames before it "
                 "(--skip-bad-frames goes on past such frames)\n",
                 t.read - 1, t.stopped_at.c_str(), t.frames);
    return 3;
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  if (!parse_args(argc, argv, &args)) return 2;
  if (!can_show(args)) return 1;
  FrameSource source;
  if (args.camera >= 0 ? !source.open_camera(args.camera) : !source.open(args.input)) return 1;
  if (!create_output_folders(args)) return 1;

  ModelSession session(kProgram);
  if (!session.open_model(args.model)) return 1;
  cv::Mat frame;
  double stamp = 0;
  StreamTotals totals;
  if (!next_good_frame(args, source, 0, 0, &frame, &stamp, &totals)) {
    if (!totals.stopped_at.empty())
      std::fprintf(stderr, "dvo_run: the first frame: %s (--skip-bad-frames goes on past it)\n",
                   totals.stopped_at.c_str());
    else
      std::fprintf(stderr, "dvo_run: the input has no %sframes\n", totals.skipped.empty() ? "" : "readable ");
    return totals.stopped_at.empty() ? 1 : 3;
  }
  Intrinsics k;
  std::string k_from;
  if (!find_intrinsics(args, source, frame, &k, &k_from) || !start_session(args, frame, k, k_from, &session)) return 1;
  if (!args.quiet) print_session(args, session, frame, k_from);

  FrameSinks sinks;
  CloudSink cloud;
  Intrinsics cloud_k;
  if (!sinks.open(args, session.info(), source.fps()) ||
      (!args.cloud.empty() && !cloud_intrinsics(k, k_from, frame, session.info(), &cloud_k)) ||
      !cloud.open(args, cloud_k))
    return 1;
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  Trajectory trajectory;
  if (!run_stream(args, source, frame, stamp, session, sinks, cloud, &trajectory, &totals)) return 1;
  if (g_stop && !args.quiet) std::fprintf(stderr, "dvo_run: stopped after %ld frames\n", totals.frames);
  sinks.close();
  if (!cloud.finish(args)) return 1;
  return finish(args, trajectory, totals, sinks);
}
