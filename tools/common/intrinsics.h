// Pinhole camera intrinsics in pixels, as the tools read and hand them to a session.
#pragma once

#include <string>

namespace dvo::tools {

struct Intrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  int width = 0, height = 0;  // the resolution they are given at (0: unknown)
  bool valid() const { return fx > 0 && fy > 0; }
};
// 'fx fy cx cy width height' (one line, '#' comments; width height may be omitted).
bool read_intrinsics_file(const std::string& path, Intrinsics* out, std::string* error);
// The same camera at out_w x out_h, pixel centres at integer coordinates (the resize convention
// of the runtime, align_corners=false): f' = f * s, c' = (c + 0.5) * s - 0.5 with s = out / in.
Intrinsics scale_intrinsics(const Intrinsics& k, int out_w, int out_h);

}  // namespace dvo::tools
