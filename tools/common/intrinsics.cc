#include "common/intrinsics.h"

#include <cerrno>
#include <cstring>
#include <iterator>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <vector>

namespace dvo::tools {
namespace {

constexpr const char* kForm =
    "one line 'fx fy cx cy width height' (pixels; width height = the resolution they are given at), or "
    "'fx fy cx cy' at the frames' resolution, or a 3x3 camera matrix 'fx 0 cx / 0 fy cy / 0 0 1' on three lines";
constexpr double kMinFocalPx = 10.0;
constexpr double kMaxFocalWidths = 100.0;

struct Row {
  int line = 0;
  std::vector<double> values;
};

std::string g(double v) {
  char b[32];
  std::snprintf(b, sizeof(b), "%g", v);
  return b;
}

// The file's numeric rows, or false with the message naming the path, the line and the form.
bool parse_rows(const std::string& path, std::vector<Row>* rows, std::string* error) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    *error = path + ": cannot read it (" + std::string(std::strerror(errno)) + ")";
    return false;
  }
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (text.find('\0') != std::string::npos) {
    *error = path + ": a binary file, not text; expected " + kForm;
    return false;
  }
  std::istringstream lines(text);
  std::string line;
  for (int n = 1; std::getline(lines, line); ++n) {
    std::string body = line.substr(0, line.find('#'));
    for (char& c : body)
      if (c == ',' || c == ';' || c == '[' || c == ']' || c == '\t' || c == '\r') c = ' ';
    std::istringstream toks(body);
    Row row;
    row.line = n;
    std::string t;
    while (toks >> t) {
      char* end = nullptr;
      const double v = std::strtod(t.c_str(), &end);
      if (end == t.c_str() || *end != '\0') {
        const std::string trimmed = body.substr(body.find_first_not_of(' ') == std::string::npos ? 0 : body.find_first_not_of(' '));
        std::string hint;
        if (!trimmed.empty() && trimmed[0] == '<')
          hint = " (an XML calibration, e.g. OpenCV's: it is not read; copy fx fy cx cy and the image size out of its "
                 "camera matrix)";
        else if (trimmed.find(':') != std::string::npos || trimmed.rfind("%YAML", 0) == 0)
          hint = " (a YAML calibration: it is not read; copy fx fy cx cy and the image size out of its camera matrix)";
        *error = path + ": line " + std::to_string(n) + ": '" + t + "' is not a number" + hint + "; expected " + kForm;
        return false;
      }
      row.values.push_back(v);
    }
    if (!row.values.empty()) rows->push_back(row);
  }
  if (rows->empty()) {
    *error = path + ": empty (no numbers); expected " + std::string(kForm);
    return false;
  }
  return true;
}

bool from_matrix(const std::string& path, int line, const double* m, Intrinsics* k, std::string* error) {
  const std::string at = path + ": line " + std::to_string(line) + ": ";
  if (m[3] != 0.0 || m[6] != 0.0 || m[7] != 0.0 || std::fabs(m[8] - 1.0) > 1e-9) {
    *error = at + "not a camera matrix [[fx 0 cx] [0 fy cy] [0 0 1]] (row 2 starts " + g(m[3]) + ", row 3 is " +
             g(m[6]) + " " + g(m[7]) + " " + g(m[8]) + "); expected " + kForm;
    return false;
  }
  if (std::fabs(m[1]) > 1e-3 * std::fmax(std::fabs(m[0]), 1.0)) {
    *error = at + "the camera matrix has a skew of " + g(m[1]) + ": a pinhole without skew is needed; expected " + kForm;
    return false;
  }
  *k = Intrinsics{m[0], m[4], m[2], m[5], 0, 0};
  return true;
}

}  // namespace

bool read_intrinsics_file(const std::string& path, Intrinsics* out, std::string* error, std::string* where) {
  std::vector<Row> rows;
  if (!parse_rows(path, &rows, error)) return false;
  const int line = rows[0].line;
  Intrinsics k;
  if (rows.size() == 1) {
    const std::vector<double>& v = rows[0].values;
    if (v.size() == 4 || v.size() == 6) {
      k = Intrinsics{v[0], v[1], v[2], v[3], 0, 0};
      if (v.size() == 6) {
        const double w = v[4], h = v[5];
        if (!(std::isfinite(w) && std::isfinite(h)) || w != std::floor(w) || h != std::floor(h) || w < 1 || h < 1 ||
            w > 1e6 || h > 1e6) {
          *error = path + ": line " + std::to_string(line) + ": width and height must be positive whole pixel counts, got " +
                   g(w) + " " + g(h) + "; expected " + kForm;
          return false;
        }
        k.width = static_cast<int>(w);
        k.height = static_cast<int>(h);
      }
    } else if (v.size() == 9) {
      if (!from_matrix(path, line, v.data(), &k, error)) return false;
    } else {
      *error = path + ": line " + std::to_string(line) + ": " + std::to_string(v.size()) + " numbers; expected " + kForm;
      return false;
    }
    if (where) *where = path + ": line " + std::to_string(line);
  } else {
    std::string counts;
    bool three_by_three = rows.size() == 3, three_by_four = rows.size() == 3;
    for (const Row& r : rows) {
      counts += (counts.empty() ? "" : "/") + std::to_string(r.values.size());
      three_by_three = three_by_three && r.values.size() == 3;
      three_by_four = three_by_four && r.values.size() == 4;
    }
    const std::string lines = "lines " + std::to_string(line) + "-" + std::to_string(rows.back().line);
    if (!three_by_three) {
      *error = path + ": " + lines + ": " + std::to_string(rows.size()) + " lines of " + counts + " numbers" +
               (three_by_four ? " (a 3x4 projection matrix? give its fx fy cx cy and the image size)" : "") +
               "; expected " + kForm;
      return false;
    }
    double m[9];
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) m[3 * r + c] = rows[r].values[c];
    if (!from_matrix(path, line, m, &k, error)) return false;
    if (where) *where = path + ": " + lines;
  }
  *out = k;
  return true;
}

bool check_intrinsics(const Intrinsics& k, int width, int height, const std::string& where, std::string* error) {
  const double v[4] = {k.fx, k.fy, k.cx, k.cy};
  const char* names[4] = {"fx", "fy", "cx", "cy"};
  std::string bad;
  for (int i = 0; i < 4; ++i)
    if (!std::isfinite(v[i])) bad += (bad.empty() ? "" : ", ") + std::string(names[i]);
  if (!bad.empty()) {
    *error = where + ": " + bad + " not finite (" + g(k.fx) + " " + g(k.fy) + " " + g(k.cx) + " " + g(k.cy) + ")";
    return false;
  }
  const bool normalised = std::fmax(std::fmax(std::fabs(k.fx), std::fabs(k.fy)), std::fmax(std::fabs(k.cx), std::fabs(k.cy))) <= 4.0;
  const std::string size = std::to_string(width) + "x" + std::to_string(height);
  for (int i = 0; i < 2; ++i) {
    if (v[i] < kMinFocalPx) {
      *error = where + ": " + names[i] + " = " + g(v[i]) + " is below " + g(kMinFocalPx) +
               " pixels, no plausible camera at " + size + "." +
               (normalised ? " These look like normalised intrinsics (fractions of the image size): multiply fx and cx "
                             "by the width (" + std::to_string(width) + ") and fy and cy by the height (" +
                                 std::to_string(height) + ")."
                           : "");
      return false;
    }
    if (v[i] > kMaxFocalWidths * width) {
      *error = where + ": " + names[i] + " = " + g(v[i]) + " pixels is above " + g(kMaxFocalWidths) + "x the width (" +
               std::to_string(width) + "): no plausible camera (intrinsics for a larger resolution? give it as 'fx fy cx cy "
               "width height')";
      return false;
    }
  }
  if (!(k.cx >= 0.0 && k.cx <= width && k.cy >= 0.0 && k.cy <= height)) {
    *error = where + ": the principal point (" + g(k.cx) + ", " + g(k.cy) + ") lies outside the " + size +
             " image (intrinsics for another resolution? give it as 'fx fy cx cy width height')";
    return false;
  }
  return true;
}

bool intrinsics_for_model(const Intrinsics& given, int frame_w, int frame_h, int model_w, int model_h,
                          const std::string& where, Intrinsics* out, std::string* error) {
  Intrinsics k = given;
  if (k.width <= 0) {
    k.width = frame_w;
    k.height = frame_h;
  }
  if (!check_intrinsics(k, k.width, k.height, where, error)) return false;
  const double aspect = (double(k.width) / k.height) / (double(frame_w) / frame_h);
  if (std::fabs(aspect - 1.0) > 0.01) {
    *error = where + ": the intrinsics are given at " + std::to_string(k.width) + "x" + std::to_string(k.height) +
             ", the frames are " + std::to_string(frame_w) + "x" + std::to_string(frame_h) +
             ": another aspect ratio (cropped or padded frames need their own intrinsics)";
    return false;
  }
  *out = scale_intrinsics(k, model_w, model_h);
  return true;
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
