// Sequences dvo_eval reads (docs/EVALUATION.md has the layouts): TUM RGB-D / Bonn RGB-D Dynamic,
// the KITTI Eigen split, NYUv2, DDAD and a plain image folder; intrinsics files; depth PNGs.
#pragma once

#include <opencv2/core.hpp>

#include <string>
#include <vector>

#include "common/intrinsics.h"
#include "trajectory.h"
#include "visp.h"

namespace dvo::tools {

// How the frames go through the model.
//   stream: in order through one session (video: TUM, Bonn, DDAD, folders)
//   pairs:  per frame, reset, push the frame before it (when there is one), then the frame (KITTI
//           Eigen: test frames are scattered over drives)
//   single: per frame, reset and push it alone (decoded against itself: NYUv2's still images)
enum class Mode { Stream, Pairs, Single };
const char* mode_name(Mode m);
bool parse_mode(const std::string& s, Mode* out);

// Where the ground-truth depth maps come from: 16-bit PNGs (value / depth_scale = metres) or a
// depth sensor's raw ViSP .bin maps, aligned to the image camera (Sequence::alignment).
enum class DepthFormat { Png, VispBin };

// Frames [first, last] (indices into Sequence::frames) over which the camera's motion is known in
// kind: still (every step should be the identity) or moving (the rotation rate is compared with
// the classical estimate). dvo_eval scores the steps first + 1 .. last.
struct Segment {
  std::string name;
  long first = 0, last = 0;
  bool still = false;
};

struct Frame {
  std::string image;
  double stamp = 0;
  std::string gt_depth;    // empty: none
  std::string prev_image;  // pairs mode
  int gt_pose = -1;        // index into Sequence::gt_poses, -1: none
};

struct Sequence {
  std::string dataset;
  std::vector<Frame> frames;
  std::vector<Mat4> gt_poses;  // camera-to-world
  std::vector<double> gt_stamps;
  double depth_scale = 1.0;  // depth PNG value / depth_scale = metres
  Mode mode = Mode::Stream;
  Intrinsics intrinsics;     // of the images, when known
  std::string intrinsics_source;
  // How ground-truth poses were matched to frames (for --dump and the report).
  std::string gt_pose_file, gt_pose_format, association;
  double max_dt = 0.02;
  DepthFormat depth_format = DepthFormat::Png;
  DepthAlignment alignment;  // VispBin
  std::vector<Segment> segments;
  std::string note;  // what the sequence is (visp: real or rendered, the camera), for the report
};

struct DatasetOptions {
  std::string dataset = "tum";  // tum, bonn, kitti, nyu, ddad, folder, visp
  std::string input;            // the sequence folder (KITTI: the raw data root; visp: ViSP-images)
  std::string sequence;         // visp: which sequence of the package (visp_sequences())
  std::string split;            // KITTI: the split file (Monodepth2's eigen test_files.txt format)
  std::string gt_depth;         // KITTI / folder: ground-truth depth folder
  std::string groundtruth;      // trajectory file (TUM or KITTI format) overriding the layout's
  std::string intrinsics;       // intrinsics file overriding the layout's
  double depth_scale = 0;       // 0: the dataset's default
  double max_dt = 0.02;         // timestamp association tolerance (s)
};

bool load_sequence(const DatasetOptions& o, Sequence* out, std::string* error);

// The images of a folder (.png, .jpg, .jpeg, .bmp, any case), sorted by name.
std::vector<std::string> list_images(const std::string& dir);

// A 16-bit (or 8-bit) single-channel depth PNG to metres (CV_32F, value / scale, 0 = invalid).
bool read_depth_png(const std::string& path, double scale, cv::Mat* out, std::string* error);
// A frame's ground-truth depth in metres (CV_32F, 0 = invalid) as the sequence stores it.
bool read_ground_truth_depth(const Sequence& s, const std::string& path, cv::Mat* out, std::string* error);

// Default evaluation settings per dataset: max depth (m), crop name, depth PNG scale.
double default_max_depth(const std::string& dataset);
const char* default_crop(const std::string& dataset);

}  // namespace dvo::tools
