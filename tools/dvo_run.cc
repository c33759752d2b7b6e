// dvo_run: streams an image folder, a TUM-style sequence or a video file through a .dvo model and
// writes, per frame, a 16-bit depth PNG (depth * 256, 0 = invalid, the KITTI convention) and a
// colour-mapped preview of inverse depth, plus the camera trajectory in TUM format.
//
//   dvo_run --model M.dvo --input DIR|rgb.txt-folder|VIDEO --out OUT [--threads 2] [--max-frames N]
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "dvo/dvo.h"
#include "trajectory.h"

namespace fs = std::filesystem;

namespace {

struct Args {
  std::string model, input, out;
  int threads = 2;
  long max_frames = -1;
  bool quiet = false;
};

void usage() {
  std::fprintf(stderr,
               "usage: dvo_run --model MODEL.dvo --input DIR|VIDEO --out OUT_DIR [--threads N] [--max-frames N] "
               "[--quiet]\n"
               "  DIR: a folder of images (sorted by name), or a TUM-style folder with rgb.txt\n");
}

bool parse_args(int argc, char** argv, Args* a) {
  for (int i = 1; i < argc; ++i) {
    const std::string k = argv[i];
    auto value = [&](std::string* dst) {
      if (i + 1 >= argc) return false;
      *dst = argv[++i];
      return true;
    };
    std::string v;
    if (k == "--model") {
      if (!value(&a->model)) return false;
    } else if (k == "--input") {
      if (!value(&a->input)) return false;
    } else if (k == "--out") {
      if (!value(&a->out)) return false;
    } else if (k == "--threads") {
      if (!value(&v)) return false;
      a->threads = std::atoi(v.c_str());
    } else if (k == "--max-frames") {
      if (!value(&v)) return false;
      a->max_frames = std::atol(v.c_str());
    } else if (k == "--quiet") {
      a->quiet = true;
    } else if (k == "-h" || k == "--help") {
      return false;
    } else {
      std::fprintf(stderr, "dvo_run: unknown option %s\n", k.c_str());
      return false;
    }
  }
  return !a->model.empty() && !a->input.empty() && !a->out.empty();
}

// A source of frames with timestamps: an image list or a video.
class FrameSource {
 public:
  bool open(const std::string& input) {
    if (fs::is_directory(input)) return open_folder(input);
    video_.open(input);
    if (!video_.isOpened()) {
      std::fprintf(stderr, "dvo_run: cannot open '%s' as a folder or a video\n", input.c_str());
      return false;
    }
    fps_ = video_.get(cv::CAP_PROP_FPS);
    if (!(fps_ > 0)) fps_ = 30.0;
    return true;
  }

  bool next(cv::Mat* bgr, double* stamp) {
    if (video_.isOpened()) {
      if (!video_.read(*bgr)) return false;
      *stamp = double(index_++) / fps_;
      return true;
    }
    if (index_ >= files_.size()) return false;
    *bgr = cv::imread(files_[index_], cv::IMREAD_COLOR);
    if (bgr->empty()) {
      std::fprintf(stderr, "dvo_run: cannot read image '%s'\n", files_[index_].c_str());
      return false;
    }
    *stamp = stamps_[index_];
    ++index_;
    return true;
  }

  long size() const { return video_.isOpened() ? long(video_.get(cv::CAP_PROP_FRAME_COUNT)) : long(files_.size()); }

 private:
  bool open_folder(const fs::path& dir) {
    const fs::path list = dir / "rgb.txt";
    if (fs::exists(list)) {  // TUM RGB-D: "timestamp filename" lines, '#' comments
      std::ifstream in(list);
      std::string line;
      while (std::getline(in, line)) {
        if (line.empty() || line[0] == '#') continue;
        std::istringstream ss(line);
        double t;
        std::string name;
        if (ss >> t >> name) {
          stamps_.push_back(t);
          files_.push_back((dir / name).string());
        }
      }
    } else {
      for (const auto& e : fs::directory_iterator(dir)) {
        std::string ext = e.path().extension().string();
        std::transform(ext.begin(), ext.end(), ext.begin(), ::tolower);
        if (ext == ".png" || ext == ".jpg" || ext == ".jpeg" || ext == ".bmp") files_.push_back(e.path().string());
      }
      std::sort(files_.begin(), files_.end());
      for (std::size_t i = 0; i < files_.size(); ++i) stamps_.push_back(double(i) / 30.0);
    }
    if (files_.empty()) {
      std::fprintf(stderr, "dvo_run: no images in '%s'\n", dir.c_str());
      return false;
    }
    return true;
  }

  cv::VideoCapture video_;
  double fps_ = 30.0;
  std::vector<std::string> files_;
  std::vector<double> stamps_;
  std::size_t index_ = 0;
};

bool check(dvo_status s, const char* what) {
  if (s == DVO_OK) return true;
  std::fprintf(stderr, "dvo_run: %s failed: %s (%s)\n", what, dvo_last_error(), dvo_status_name(s));
  return false;
}

void write_outputs(const fs::path& out, long index, const dvo_frame_result& r) {
  const cv::Mat depth(r.depth_height, r.depth_width, CV_32F, const_cast<float*>(r.depth),
                      std::size_t(r.depth_stride) * sizeof(float));
  cv::Mat depth16;
  depth.convertTo(depth16, CV_16U, 256.0);
  char name[32];
  std::snprintf(name, sizeof(name), "%06ld.png", index);
  cv::imwrite((out / "depth" / name).string(), depth16);

  // Preview: inverse depth stretched between its 2nd and 98th percentiles.
  cv::Mat inv = 1.0f / depth;
  std::vector<float> v(inv.begin<float>(), inv.end<float>());
  std::nth_element(v.begin(), v.begin() + v.size() / 50, v.end());
  const float lo = v[v.size() / 50];
  std::nth_element(v.begin(), v.begin() + v.size() * 49 / 50, v.end());
  const float hi = std::max(v[v.size() * 49 / 50], lo + 1e-6f);
  cv::Mat grey, colour;
  inv.convertTo(grey, CV_8U, 255.0 / (hi - lo), -255.0 * lo / (hi - lo));
  cv::applyColorMap(grey, colour, cv::COLORMAP_MAGMA);
  cv::imwrite((out / "preview" / name).string(), colour);
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  if (!parse_args(argc, argv, &args)) {
    usage();
    return 2;
  }
  FrameSource source;
  if (!source.open(args.input)) return 1;
  const fs::path out(args.out);
  std::error_code ec;
  fs::create_directories(out / "depth", ec);
  fs::create_directories(out / "preview", ec);
  if (ec) {
    std::fprintf(stderr, "dvo_run: cannot create '%s': %s\n", args.out.c_str(), ec.message().c_str());
    return 1;
  }

  dvo_model* model = nullptr;
  if (!check(dvo_model_open_file(args.model.c_str(), &model), "opening the model")) return 1;
  dvo_model_info info;
  dvo_model_get_info(model, &info);

  cv::Mat frame, rgb;
  double stamp = 0;
  if (!source.next(&frame, &stamp)) {
    std::fprintf(stderr, "dvo_run: the input has no frames\n");
    return 1;
  }
  dvo_session_options options = dvo_session_default_options();
  options.num_threads = args.threads;
  options.input_width = frame.cols;
  options.input_height = frame.rows;
  options.pixel_format = DVO_PIXEL_BGR8;  // OpenCV's order; the session swaps channels itself
  dvo_arena_info arena;
  if (!check(dvo_session_arena_size(model, &options, &arena), "sizing the arena")) return 1;
  dvo_session* session = nullptr;
  if (!check(dvo_session_create(model, &options, &session), "creating the session")) return 1;
  if (!args.quiet)
    std::fprintf(stderr,
                 "dvo_run: model %s (%s) %dx%d, frames %dx%d, %d threads, arena %.2f MiB (lower bound %.2f MiB)\n",
                 info.name, info.variant, info.width, info.height, frame.cols, frame.rows, options.num_threads,
                 arena.arena_bytes / 1048576.0, arena.lower_bound_bytes / 1048576.0);

  dvo::tools::Trajectory trajectory;
  const long total = args.max_frames >= 0 ? std::min(args.max_frames, source.size()) : source.size();
  double total_ms = 0;
  long count = 0;
  do {
    if (args.max_frames >= 0 && count >= args.max_frames) break;
    if (!frame.isContinuous()) frame = frame.clone();
    const dvo_image image{frame.data, frame.cols, frame.rows, static_cast<int>(frame.step[0])};
    dvo_frame_result result;
    const auto t0 = std::chrono::steady_clock::now();
    if (!check(dvo_session_push_frame(session, &image, &result), "push_frame")) return 1;
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    total_ms += ms;
    trajectory.push(stamp, result.pose);
    write_outputs(out, count, result);
    ++count;
    if (!args.quiet)
      std::fprintf(stderr, "\rframe %ld/%ld  %.1f ms  %.1f fps   ", count, total, ms, 1000.0 * count / total_ms);
  } while (source.next(&frame, &stamp));
  if (!args.quiet) std::fprintf(stderr, "\n");

  const std::string traj = (out / "trajectory.txt").string();
  if (!trajectory.write_tum(traj)) {
    std::fprintf(stderr, "dvo_run: cannot write %s\n", traj.c_str());
    return 1;
  }
  std::printf("dvo_run: %ld frames, mean %.2f ms/frame (%.1f fps); depth PNGs (x256) in %s/depth, previews in "
              "%s/preview, trajectory %s\n",
              count, total_ms / std::max(1L, count), 1000.0 * count / std::max(1e-9, total_ms), args.out.c_str(),
              args.out.c_str(), traj.c_str());
  dvo_session_destroy(session);
  dvo_model_close(model);
  return 0;
}
