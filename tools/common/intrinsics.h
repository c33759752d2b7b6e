// Pinhole camera intrinsics in pixels, as the tools read and hand them to a session.
#pragma once

#include <string>

namespace dvo::tools {

struct Intrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  int width = 0, height = 0;  // the resolution they are given at (0: unknown)
  bool valid() const { return fx > 0 && fy > 0; }
};

// The forms of models/crocodvo/data/intrinsics.py, with its messages: one line 'fx fy cx cy width
// height', or 'fx fy cx cy' (at the frames' resolution), or a 3x3 camera matrix on three lines
// (or nine numbers on one); numbers separated by spaces, tabs or commas ('[', ']', ';' ignored),
// '#' comments. Anything else is refused naming the path, the line and the expected form. The
// values are not checked here (check_intrinsics). `where` (optional) gets "PATH: line N".
bool read_intrinsics_file(const std::string& path, Intrinsics* out, std::string* error, std::string* where = nullptr);

// Values no camera has, refused as models/crocodvo/data/intrinsics.py's check_intrinsics does, at
// width x height (the resolution k is given at): non-finite, fx or fy below 10 pixels (with a hint
// when they look normalised) or above 100 x the width, the principal point outside the image.
// `where` names the source in the message.
bool check_intrinsics(const Intrinsics& k, int width, int height, const std::string& where, std::string* error);

// Intrinsics as a user gave them (at k.width x k.height, or without a size at the frames'
// frame_w x frame_h) checked (check_intrinsics, and the frames' aspect ratio: scaling per axis to
// frames of another shape would make another camera) and scaled to the model's model_w x model_h.
// `where` names the source in the message.
bool intrinsics_for_model(const Intrinsics& given, int frame_w, int frame_h, int model_w, int model_h,
                          const std::string& where, Intrinsics* out, std::string* error);

// The same camera at out_w x out_h, pixel centres at integer coordinates (the resize convention
// of the runtime, align_corners=false): f' = f * s, c' = (c + 0.5) * s - 0.5 with s = out / in.
Intrinsics scale_intrinsics(const Intrinsics& k, int out_w, int out_h);

}  // namespace dvo::tools
