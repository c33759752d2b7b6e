// The real camera sequences of Debian's visp-images-data package (ViSP's test images,
// /usr/share/visp-images-data/ViSP-images) as dvo_eval sequences, and the package's formats: the
// XML camera calibration, the raw depth .bin files, 4x4 text matrices, and the alignment of a
// depth sensor's map to the image camera. docs/EVALUATION.md, "Real cameras (ViSP)", has the
// sequences and every choice made here.
#pragma once

#include <opencv2/core.hpp>

#include <string>
#include <vector>

#include "common/intrinsics.h"
#include "trajectory.h"

namespace dvo::tools {

// <camera><px>..</px><py>..</py><u0>..</u0><v0>..</v0></camera> of a ViSP configuration file
// (vpXmlParserCamera's perspective projection without distortion): fx = px, fy = py, cx = u0,
// cy = v0, pixel centres at integer coordinates. The resolution is not in the file (0 x 0).
bool read_visp_camera_xml(const std::string& path, Intrinsics* out, std::string* error);

// 16 numbers, row-major (vpHomogeneousMatrix::load's text: four lines of four).
bool read_matrix4(const std::string& path, Mat4* out, std::string* error);

// A raw depth map as ViSP's RGB-D tests write and read it: uint32 height, uint32 width (little
// endian), then height x width uint16 little endian, row-major. CV_16U; the file size must match.
bool read_visp_depth_bin(const std::string& path, cv::Mat* out, std::string* error);

// librealsense's inverse Brown-Conrady model, how the SR300's depth camera deprojects a pixel:
// with (x, y) = ((u - cx) / fx, (v - cy) / fy) and r2 = x^2 + y^2, f = 1 + k1 r2 + k2 r2^2 + k3 r2^3,
// the ray is (x f + 2 p1 x y + p2 (r2 + 2 x^2), y f + 2 p2 x y + p1 (r2 + 2 y^2), 1). All zero:
// a pinhole.
struct InverseBrownConrady {
  double k1 = 0, k2 = 0, p1 = 0, p2 = 0, k3 = 0;
};

// A depth sensor's map seen from the image camera.
struct DepthAlignment {
  Intrinsics depth;                 // at the raw map's resolution
  Intrinsics color;                 // at the image's resolution: width x height is the output's size
  InverseBrownConrady depth_model;  // the depth camera's deprojection
  Mat4 color_from_depth = identity4();  // X_color = color_from_depth X_depth (metres)
  double unit = 0.001;              // metres per raw depth unit
};

// The depth map (raw, CV_16U, 0 = no measurement) in the image camera (CV_32F metres, 0 = none),
// a z-buffer splat: every measured depth pixel is a square [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5];
// its four corners are deprojected at its depth, moved into the image camera and projected; the
// image pixels (squares around integer centres) that overlap the bounding box of the four
// projections take the depth z_color of the pixel's centre point, the nearest wherever several
// land. Overlap rather than "centre inside" keeps the sensor's millimetre noise from opening
// one-pixel gaps between neighbours; image pixels no point reaches (occlusions) stay 0.
cv::Mat align_depth_to_color(const cv::Mat& raw, const DepthAlignment& a);

// How well a depth map's edges sit on its image's edges, the check of an alignment: depth edges are
// the valid pixels next to an invalid one or, across a jump of more than 3 % (4-neighbours), on
// its near side; image edges are cv::Canny(grey, 50, 150). Returns the median distance (pixels)
// from the depth edges to the nearest image edge, NaN without depth edges; the two edge masks
// (CV_8U, 255 = edge) go to *depth_edges and *image_edges when not null.
double depth_edge_distance(const cv::Mat& grey, const cv::Mat& depth, cv::Mat* depth_edges = nullptr,
                           cv::Mat* image_edges = nullptr);

// The sequences, by --sequence name.
struct VispSequence {
  const char* name;
  const char* what;  // one line for the report
};
const std::vector<VispSequence>& visp_sequences();

// --dataset visp: the sequence o.sequence of the package under o.input (the ViSP-images folder).
struct DatasetOptions;
struct Sequence;
bool load_visp(const DatasetOptions& o, Sequence* s, std::string* error);

}  // namespace dvo::tools
