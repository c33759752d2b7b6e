#include "common/args.h"

#include <cstdio>
#include <cstdlib>
#include <utility>

namespace dvo::tools {
namespace {

// strtod over the whole value; an empty value reads as 0, as the tools have always taken it.
bool parse_double(const std::string& name, const std::string& v, double* out, std::string* error) {
  char* end = nullptr;
  *out = std::strtod(v.c_str(), &end);
  if (!end || *end) {
    *error = name + ": '" + v + "' is not a number";
    return false;
  }
  return true;
}

}  // namespace

ArgParser::ArgParser(std::string program, std::string usage)
    : program_(std::move(program)), usage_(std::move(usage)) {}

ArgParser& ArgParser::add(const std::string& name, bool takes_value, ValueParser apply) {
  options_.push_back(Option{name, takes_value, std::move(apply)});
  return *this;
}

ArgParser& ArgParser::flag(const std::string& name, bool* dst, bool value) {
  return add(name, false, [dst, value](const std::string&, std::string*) {
    *dst = value;
    return true;
  });
}

ArgParser& ArgParser::text(const std::string& name, std::string* dst) {
  return add(name, true, [dst](const std::string& v, std::string*) {
    *dst = v;
    return true;
  });
}

ArgParser& ArgParser::number(const std::string& name, double* dst) {
  return add(name, true, [name, dst](const std::string& v, std::string* error) {
    return parse_double(name, v, dst, error);
  });
}

ArgParser& ArgParser::number(const std::string& name, int* dst) {
  return add(name, true, [name, dst](const std::string& v, std::string* error) {
    double d = 0;
    if (!parse_double(name, v, &d, error)) return false;
    *dst = static_cast<int>(d);
    return true;
  });
}

ArgParser& ArgParser::number(const std::string& name, long* dst) {
  return add(name, true, [name, dst](const std::string& v, std::string* error) {
    double d = 0;
    if (!parse_double(name, v, &d, error)) return false;
    *dst = static_cast<long>(d);
    return true;
  });
}

ArgParser& ArgParser::value(const std::string& name, ValueParser parse) { return add(name, true, std::move(parse)); }

ArgParser& ArgParser::positionals(std::vector<std::string>* dst) {
  positionals_ = dst;
  return *this;
}

const ArgParser::Option* ArgParser::find(const std::string& name) const {
  for (const Option& o : options_)
    if (o.name == name) return &o;
  return nullptr;
}

ArgParser::Result ArgParser::parse(int argc, char** argv) const {
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "-h" || arg == "--help") return Result::Help;
    const Option* o = find(arg);
    if (!o) {
      if (positionals_ && (arg.empty() || arg[0] != '-')) {
        positionals_->push_back(arg);
        continue;
      }
      error("unknown option " + arg);
      return Result::Error;
    }
    std::string v, message;
    if (o->takes_value) {
      if (i + 1 >= argc) {
        error(arg + " needs a value");
        return Result::Error;
      }
      v = argv[++i];
    }
    if (!o->apply(v, &message)) {
      error(message);
      return Result::Error;
    }
  }
  return Result::Ok;
}

void ArgParser::print_usage() const { std::fputs(usage_.c_str(), stderr); }

void ArgParser::error(const std::string& message) const {
  std::fprintf(stderr, "%s: %s\n", program_.c_str(), message.c_str());
}

}  // namespace dvo::tools
