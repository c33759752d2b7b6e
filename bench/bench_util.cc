#include "bench_util.h"

#include <dirent.h>
#include <sched.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <numeric>

namespace dvo_bench {

// ---- statistics ---------------------------------------------------------------------------------
double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double pos = q / 100.0 * double(v.size() - 1);
  const std::size_t lo = std::size_t(std::floor(pos));
  const std::size_t hi = std::min(lo + 1, v.size() - 1);
  const double frac = pos - double(lo);
  return v[lo] + (v[hi] - v[lo]) * frac;
}

Summary summarize(const std::vector<double>& v) {
  Summary s;
  s.count = v.size();
  if (v.empty()) return s;
  s.median = percentile(v, 50);
  s.p10 = percentile(v, 10);
  s.p90 = percentile(v, 90);
  s.mean = std::accumulate(v.begin(), v.end(), 0.0) / double(v.size());
  s.min = *std::min_element(v.begin(), v.end());
  s.max = *std::max_element(v.begin(), v.end());
  return s;
}

// ---- the machine ------------------------------------------------------------------------------
ResidentMemory read_resident_memory() {
  ResidentMemory m;
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line)) {
    if (line.rfind("VmRSS:", 0) == 0) m.vm_rss_kib = std::atol(line.c_str() + 6);
    if (line.rfind("VmHWM:", 0) == 0) m.vm_hwm_kib = std::atol(line.c_str() + 6);
  }
  return m;
}

std::string cpu_model_name() {
  std::ifstream f("/proc/cpuinfo");
  std::string line;
  while (std::getline(f, line)) {
    if (line.rfind("model name", 0) == 0) {
      const std::size_t colon = line.find(':');
      if (colon != std::string::npos) {
        std::size_t b = colon + 1;
        while (b < line.size() && line[b] == ' ') ++b;
        return line.substr(b);
      }
    }
  }
  return "unknown";
}

std::string read_loadavg() {
  std::ifstream f("/proc/loadavg");
  std::string a, b, c;
  if (!(f >> a >> b >> c)) return "unknown";
  return a + " " + b + " " + c;
}

std::vector<int> allowed_cpus() {
  std::vector<int> cpus;
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) != 0) return cpus;
  for (int c = 0; c < CPU_SETSIZE; ++c)
    if (CPU_ISSET(c, &set)) cpus.push_back(c);
  return cpus;
}

std::vector<int> thread_ids() {
  std::vector<int> ids;
  DIR* d = opendir("/proc/self/task");
  if (!d) return ids;
  while (dirent* e = readdir(d)) {
    if (e->d_name[0] < '0' || e->d_name[0] > '9') continue;
    ids.push_back(std::atoi(e->d_name));
  }
  closedir(d);
  std::sort(ids.begin(), ids.end());
  return ids;
}

int current_tid() { return int(syscall(SYS_gettid)); }

bool pin_thread(int tid, int cpu) { return restrict_thread(tid, {cpu}); }

bool restrict_thread(int tid, const std::vector<int>& cpus) {
  cpu_set_t set;
  CPU_ZERO(&set);
  for (int c : cpus) CPU_SET(c, &set);
  return sched_setaffinity(tid, sizeof(set), &set) == 0;
}

// ---- JSON -------------------------------------------------------------------------------------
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

void Json::key(const char* k) {
  if (!first_.empty()) {
    if (!first_.back()) out_ += pretty_ ? "," : ", ";
    first_.back() = false;
    if (pretty_) out_ += "\n" + std::string(2 * first_.size(), ' ');
  }
  if (k) out_ += "\"" + json_escape(k) + "\": ";
}

Json& Json::begin_object(const char* k) {
  key(k);
  out_ += "{";
  first_.push_back(true);
  return *this;
}

Json& Json::close(char bracket) {
  const bool empty = first_.back();
  first_.pop_back();
  if (!empty && pretty_) out_ += "\n" + std::string(2 * first_.size(), ' ');
  out_ += bracket;
  return *this;
}

Json& Json::end_object() { return close('}'); }

Json& Json::begin_array(const char* k) {
  key(k);
  out_ += "[";
  first_.push_back(true);
  return *this;
}

Json& Json::end_array() { return close(']'); }

Json& Json::num(const char* k, double v) {
  key(k);
  if (!std::isfinite(v)) {
    out_ += "null";
  } else {
    char buf[64];
    std::snprintf(buf, sizeof(buf), "%.6g", v);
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

Json& Json::summary(const char* k, const Summary& s) {
  begin_object(k);
  num("median", s.median).num("p10", s.p10).num("p90", s.p90).num("mean", s.mean);
  num("min", s.min).num("max", s.max).integer("count", (long long)s.count);
  return end_object();
}

}  // namespace dvo_bench
