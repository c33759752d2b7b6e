// The command line of the tools and dvo_bench: "--flag VALUE" and boolean "--flag" options in any
// order (the last of a repeated flag wins), -h / --help, and optionally positional arguments.
// Every error names its flag and goes to stderr as "PROGRAM: ...". What follows an error (the
// usage text, the exit status) is the tool's choice: each keeps the one it always had.
#pragma once

#include <functional>
#include <string>
#include <vector>

namespace dvo::tools {

class ArgParser {
 public:
  enum class Result { Ok, Help, Error };
  // Reads a flag's value into the caller's variable; false (with *error, without the program's
  // name) when the value is refused.
  using ValueParser = std::function<bool(const std::string& value, std::string* error)>;

  // `usage`: the text print_usage() writes, as the tool words it.
  ArgParser(std::string program, std::string usage);

  // A boolean flag: its presence stores `value` (false for the --no-... flags).
  ArgParser& flag(const std::string& name, bool* dst, bool value = true);
  // A flag whose value is kept as given.
  ArgParser& text(const std::string& name, std::string* dst);
  // A flag whose value must be a whole number in strtod's syntax ("--x: 'v' is not a number");
  // the integer forms keep its integer part.
  ArgParser& number(const std::string& name, double* dst);
  ArgParser& number(const std::string& name, int* dst);
  ArgParser& number(const std::string& name, long* dst);
  // A flag with a value the tool parses and checks itself.
  ArgParser& value(const std::string& name, ValueParser parse);
  // Arguments that do not start with '-'; without this they are unknown options.
  ArgParser& positionals(std::vector<std::string>* dst);

  // Stops at the first error or at -h / --help.
  Result parse(int argc, char** argv) const;
  void print_usage() const;
  // "PROGRAM: message" on stderr, for the checks a tool makes after parse().
  void error(const std::string& message) const;

 private:
  struct Option {
    std::string name;
    bool takes_value = false;
    ValueParser apply;  // boolean flags ignore the value
  };
  const Option* find(const std::string& name) const;
  ArgParser& add(const std::string& name, bool takes_value, ValueParser apply);

  std::string program_, usage_;
  std::vector<Option> options_;
  std::vector<std::string>* positionals_ = nullptr;
};

}  // namespace dvo::tools
