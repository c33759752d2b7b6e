#include "common/json.h"

#include <cmath>
#include <cstdio>

namespace dvo::tools {

std::string json_escape(const std::string& s) {
  std::string o;
  for (unsigned char c : s) {
    switch (c) {
      case '"': o += "\\\""; break;
      case '\\': o += "\\\\"; break;
      case '\n': o += "\\n"; break;
      case '\t': o += "\\t"; break;
      default:
        if (c < 0x20) {
          char buf[8];
          std::snprintf(buf, sizeof(buf), "\\u%04x", c);
          o += buf;
        } else {
          o += char(c);
        }
    }
  }
  return o;
}

Json::Json(Layout layout, int digits) : one_line_(layout == Layout::OneLine), digits_(digits) {}

void Json::newline_and_indent(std::size_t depth) { out_ += "\n" + std::string(2 * depth, ' '); }

// Everything a value needs before it: the comma after the previous member, the line break of a
// pretty container, the key inside an object.
void Json::key(const char* k) {
  if (!open_.empty()) {
    Container& c = open_.back();
    if (!c.empty) out_ += c.one_line ? ", " : ",";
    c.empty = false;
    if (!c.one_line) newline_and_indent(open_.size());
  }
  if (k) out_ += "\"" + json_escape(k) + "\": ";
}

Json& Json::open(const char* k, char bracket, Layout layout) {
  key(k);
  out_ += bracket;
  Container c;
  c.one_line = one_line_ || layout == Layout::OneLine || (!open_.empty() && open_.back().one_line);
  open_.push_back(c);
  return *this;
}

Json& Json::close(char bracket) {
  const Container c = open_.back();
  open_.pop_back();
  if (!c.empty && !c.one_line) newline_and_indent(open_.size());
  out_ += bracket;
  return *this;
}

Json& Json::begin_object(const char* k, Layout layout) { return open(k, '{', layout); }
Json& Json::end_object() { return close('}'); }
Json& Json::begin_array(const char* k, Layout layout) { return open(k, '[', layout); }
Json& Json::end_array() { return close(']'); }

Json& Json::num(const char* k, double v) {
  key(k);
  if (!std::isfinite(v)) {
    out_ += "null";
  } else {
    char buf[64];
    std::snprintf(buf, sizeof(buf), "%.*g", digits_, v);
    out_ += buf;
  }
  return *this;
}

Json& Json::num(double v) { return num(nullptr, v); }

Json& Json::integer(const char* k, long long v) {
  key(k);
  out_ += std::to_string(v);
  return *this;
}

Json& Json::integer(long long v) { return integer(nullptr, v); }

Json& Json::str(const char* k, const std::string& v) {
  key(k);
  out_ += "\"" + json_escape(v) + "\"";
  return *this;
}

Json& Json::boolean(const char* k, bool v) {
  key(k);
  out_ += v ? "true" : "false";
  return *this;
}

Json& Json::null(const char* k) {
  key(k);
  out_ += "null";
  return *this;
}

}  // namespace dvo::tools
