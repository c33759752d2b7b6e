#include "common/tum.h"

#include <filesystem>
#include <fstream>
#include <sstream>

namespace fs = std::filesystem;

namespace dvo::tools {
namespace {

bool is_blank_or_comment(const std::string& line) {
  const std::size_t first = line.find_first_not_of(" \t");
  return first == std::string::npos || line[first] == '#' || line[first] == '\r';
}

}  // namespace

bool for_each_data_line(const std::string& path,
                        const std::function<bool(int line_number, const std::string& text)>& data_line,
                        std::string* error) {
  std::ifstream in(path);
  if (!in) {
    *error = "cannot open " + path;
    return false;
  }
  std::string line;
  for (int number = 1; std::getline(in, line); ++number)
    if (!is_blank_or_comment(line) && !data_line(number, line)) return false;
  return true;
}

bool read_timed_file_list(const std::string& path, TimedFiles* out, std::string* error) {
  const fs::path folder = fs::path(path).parent_path();
  return for_each_data_line(
      path,
      [&](int, const std::string& text) {
        std::istringstream ss(text);
        double stamp;
        std::string name;
        if (ss >> stamp >> name) {
          out->stamps.push_back(stamp);
          out->files.push_back((folder / name).string());
        }
        return true;
      },
      error);
}

}  // namespace dvo::tools
