#include "common/intrinsics.h"

#include <cmath>
#include <fstream>
#include <sstream>

namespace dvo::tools {

bool read_intrinsics_file(const std::string& path, Intrinsics* out, std::string* error) {
  std::ifstream in(path);
  if (!in) {
    *error = "cannot open the intrinsics file " + path;
    return false;
  }
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ss(line);
    Intrinsics k;
    if (!(ss >> k.fx >> k.fy >> k.cx >> k.cy)) break;
    double w = 0, h = 0;
    if (ss >> w >> h) {
      k.width = static_cast<int>(std::lround(w));
      k.height = static_cast<int>(std::lround(h));
    }
    if (!k.valid() || !std::isfinite(k.cx) || !std::isfinite(k.cy)) break;
    *out = k;
    return true;
  }
  *error = path + ": expected one line 'fx fy cx cy [width height]' with fx, fy > 0";
  return false;
}

Intrinsics scale_intrinsics(const Intrinsics& k, int out_w, int out_h) {
  if (k.width <= 0 || k.height <= 0) {
    Intrinsics r = k;
    r.width = out_w;
    r.height = out_h;
    return r;
  }
  const double sx = double(out_w) / k.width, sy = double(out_h) / k.height;
  Intrinsics r;
  r.fx = k.fx * sx;
  r.fy = k.fy * sy;
  r.cx = (k.cx + 0.5) * sx - 0.5;
  r.cy = (k.cy + 0.5) * sy - 0.5;
  r.width = out_w;
  r.height = out_h;
  return r;
}

}  // namespace dvo::tools
