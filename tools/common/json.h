// A small streaming JSON writer, shared by the tools and dvo_bench: objects, arrays, numbers,
// strings, booleans and null, commas and indentation written for the caller. No OpenCV, no Eigen:
// it builds wherever the runtime does (dvo_bench and dvo_dump_outputs link it in every build).
#pragma once

#include <string>
#include <vector>

namespace dvo::tools {

class Json {
 public:
  // Pretty: one member a line, two spaces of indentation a level. OneLine: members separated by
  // ", " on one line (JSON lines; and the compact records inside a pretty report).
  enum class Layout { Pretty, OneLine };

  // `digits`: significant digits of num() (%.*g); 17 writes every double so that it reads back
  // exactly, the default 6 suits timings.
  explicit Json(Layout layout = Layout::Pretty, int digits = 6);

  // `key` is null for the top level and for array elements. A container inside a OneLine one is
  // OneLine too, whatever it asks for.
  Json& begin_object(const char* key = nullptr, Layout layout = Layout::Pretty);
  Json& end_object();
  Json& begin_array(const char* key = nullptr, Layout layout = Layout::Pretty);
  Json& end_array();
  Json& num(const char* key, double v);  // null when not finite
  Json& num(double v);
  Json& integer(const char* key, long long v);
  Json& integer(long long v);
  Json& str(const char* key, const std::string& v);
  Json& boolean(const char* key, bool v);
  Json& null(const char* key);
  const std::string& text() const { return out_; }

 private:
  struct Container {
    bool empty = true;
    bool one_line = false;
  };
  void key(const char* k);
  Json& open(const char* k, char bracket, Layout layout);
  Json& close(char bracket);
  void newline_and_indent(std::size_t depth);

  bool one_line_;
  int digits_;
  std::string out_;
  std::vector<Container> open_;
};

// `s` with JSON's escapes, without the quotes.
std::string json_escape(const std::string& s);

}  // namespace dvo::tools
