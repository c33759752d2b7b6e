// dvo_bench helpers: summary statistics, /proc readers, thread pinning, summaries in JSON.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include "common/json.h"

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
// Where the resident pages are now (/proc/self/smaps, KiB): the model file's mapping, the other
// threads' stacks (the mappings holding their stack pointers), other anonymous memory (the heap
// and anonymous mappings: packed weights, the arena, the rest of the process), [stack], and other
// files (libraries, and any other mapped file). All 0 without /proc.
struct MemoryAccount {
  long model_file_kib = 0, thread_stacks_kib = 0, anonymous_kib = 0, main_stack_kib = 0, other_files_kib = 0;
  int thread_stacks = 0;        // threads whose stack was found
  int threads_not_located = 0;  // threads running when asked (their stacks count as anonymous)
};
MemoryAccount read_memory_account(const std::string& model_path);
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
// `s` as an object {median, p10, p90, mean, min, max, count} under `key`.
void summary_json(dvo::tools::Json& j, const char* key, const Summary& s);

}  // namespace dvo_bench
