// The text files of the TUM RGB-D benchmark layout: data lines among '#' comment lines and blank
// lines.
//   rgb.txt, depth.txt   'timestamp path' lines, the path relative to the list's folder
//                        (read_timed_file_list)
//   groundtruth.txt      'timestamp tx ty tz qx qy qz qw' lines (read_trajectory in
//                        tools/trajectory.h, which reads KITTI's 12-number lines too)
#pragma once

#include <functional>
#include <string>
#include <vector>

namespace dvo::tools {

// Calls `data_line(line_number, text)` (1-based; the text without its line break) for every line
// that is neither blank nor a comment (first non-blank character '#'), until it returns false.
// False when the file cannot be opened (*error "cannot open PATH") or `data_line` stopped.
bool for_each_data_line(const std::string& path,
                        const std::function<bool(int line_number, const std::string& text)>& data_line,
                        std::string* error);

struct TimedFiles {
  std::vector<double> stamps;
  std::vector<std::string> files;  // joined to the list's folder
};
// 'timestamp path' lines (a line that does not start with a number and a name is passed over).
// False only when the file cannot be opened: an empty list is for the caller to refuse or not.
bool read_timed_file_list(const std::string& path, TimedFiles* out, std::string* error);

}  // namespace dvo::tools
