#include "bench_util.h"

#include <dirent.h>
#include <sched.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <climits>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <numeric>
#include <sstream>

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

namespace {

// The stack pointer of thread `tid` while it waits in a system call (/proc/self/task/TID/syscall:
// "nr arg0..arg5 sp pc"), or 0 while it runs. Idle pool workers wait in futex or sched_yield.
uintptr_t waiting_stack_pointer(int tid) {
  std::ifstream f("/proc/self/task/" + std::to_string(tid) + "/syscall");
  std::vector<std::string> fields;
  for (std::string w; f >> w;) fields.push_back(w);
  if (fields.size() < 9) return 0;
  return uintptr_t(std::strtoull(fields[7].c_str(), nullptr, 16));
}

// The other threads' stack pointers; a thread seen running is asked again for up to ~50 ms.
std::vector<uintptr_t> other_threads_stack_pointers(int* not_located) {
  std::vector<uintptr_t> sps;
  *not_located = 0;
  const int self = current_tid();
  for (int tid : thread_ids()) {
    if (tid == self) continue;
    uintptr_t sp = 0;
    for (int tries = 0; tries < 50 && sp == 0; ++tries) {
      sp = waiting_stack_pointer(tid);
      if (sp == 0) usleep(1000);
    }
    if (sp) sps.push_back(sp);
    else ++*not_located;
  }
  return sps;
}

}  // namespace

MemoryAccount read_memory_account(const std::string& model_path) {
  MemoryAccount a;
  const std::vector<uintptr_t> stack_pointers = other_threads_stack_pointers(&a.threads_not_located);
  char real[PATH_MAX];
  const std::string model = realpath(model_path.c_str(), real) ? real : model_path;
  std::ifstream f("/proc/self/smaps");
  std::string line;
  long* into = nullptr;  // the current mapping's bucket
  while (std::getline(f, line)) {
    const std::size_t dash = line.find('-');
    const bool header = dash != std::string::npos && dash > 0 && std::isxdigit(static_cast<unsigned char>(line[0])) &&
                        line.find(' ') > dash;
    if (header) {
      // "lo-hi perms offset dev inode [path]": the path is whatever follows the fifth field.
      std::istringstream fields(line);
      std::string range, perms, offset, dev, inode, path;
      fields >> range >> perms >> offset >> dev >> inode;
      std::getline(fields >> std::ws, path);
      const uintptr_t lo = uintptr_t(std::strtoull(range.c_str(), nullptr, 16));
      const uintptr_t hi = uintptr_t(std::strtoull(range.c_str() + range.find('-') + 1, nullptr, 16));
      const int stacks_here = int(std::count_if(stack_pointers.begin(), stack_pointers.end(),
                                                [&](uintptr_t sp) { return sp >= lo && sp < hi; }));
      a.thread_stacks += path.empty() ? stacks_here : 0;
      if (path == model) into = &a.model_file_kib;
      else if (path.empty() && stacks_here > 0) into = &a.thread_stacks_kib;
      else if (path == "[stack]") into = &a.main_stack_kib;
      else if (path.empty() || path == "[heap]" || path[0] == '[') into = &a.anonymous_kib;
      else into = &a.other_files_kib;
    } else if (into && line.rfind("Rss:", 0) == 0) {
      *into += std::atol(line.c_str() + 4);
    }
  }
  return a;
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
void summary_json(dvo::tools::Json& j, const char* key, const Summary& s) {
  j.begin_object(key);
  j.num("median", s.median).num("p10", s.p10).num("p90", s.p90).num("mean", s.mean);
  j.num("min", s.min).num("max", s.max).integer("count", (long long)s.count);
  j.end_object();
}

}  // namespace dvo_bench
