// dvo_bench helpers: summary statistics, /proc readers, thread pinning, a small JSON writer.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

namespace dvo_bench {

// ---- statistics ---------------------------------------------------------------------------------
struct Summary {
  double median = 0, p10 = 0, p90 = 0, mean = 0, min = 0, max = 0;
  std::size_t count = 0;
};
// Percentile q in [0, 100] with linear interpolation between order statistics (numpy's default).
double percentile(std::vector<double> v, double q);
Summary summarize(const std::vector<double>& v);

// ---- the machine ------------------------------------------------------------------------------
// VmRSS and VmHWM of this process in KiB (0 when /proc is unavailable).
struct ResidentMemory {
  long vm_rss_kib = 0, vm_hwm_kib = 0;
};
ResidentMemory read_resident_memory();
std::string cpu_model_name();   // /proc/cpuinfo "model name", or "unknown"
std::string read_loadavg();     // the first three fields of /proc/loadavg, or "unknown"
std::vector<int> allowed_cpus();  // this thread's affinity mask, in order
std::vector<int> thread_ids();  // /proc/self/task entries
int current_tid();
// Pins thread `tid` to one CPU; false (errno kept) when not allowed.
bool pin_thread(int tid, int cpu);
// Restricts thread `tid` to a set of CPUs.
bool restrict_thread(int tid, const std::vector<int>& cpus);

// ---- JSON -------------------------------------------------------------------------------------
// Minimal streaming writer: objects, arrays, numbers, strings, booleans. Commas are automatic;
// pretty = false writes everything on one line (JSON lines).
class Json {
 public:
  explicit Json(bool pretty = true) : pretty_(pretty) {}
  Json& begin_object(const char* key = nullptr);
  Json& end_object();
  Json& begin_array(const char* key = nullptr);
  Json& end_array();
  Json& num(const char* key, double v);
  Json& num(double v);
  Json& integer(const char* key, long long v);
  Json& str(const char* key, const std::string& v);
  Json& boolean(const char* key, bool v);
  Json& null(const char* key);
  Json& summary(const char* key, const Summary& s);
  const std::string& text() const { return out_; }

 private:
  void key(const char* k);
  Json& close(char bracket);
  bool pretty_;
  std::string out_;
  std::vector<bool> first_;  // per open container: nothing written yet
};
std::string json_escape(const std::string& s);

}  // namespace dvo_bench
