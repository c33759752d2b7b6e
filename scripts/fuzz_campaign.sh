#!/usr/bin/env bash
# A fuzzing campaign (docs/RELIABILITY.md, "Fuzzing"): the libFuzzer harnesses of tests/fuzz in
# turn, each with libFuzzer's fork mode on every core, for a share of HOURS; then the committed
# corpus merged with what they found (scripts/ci_fuzz.sh --merge), and the figures written.
#
#   bash scripts/fuzz_campaign.sh HOURS                  # e.g. 1.5; not part of .ci/run
#   bash scripts/fuzz_campaign.sh HOURS HARNESS...       # only those, sharing HOURS by their weights
#
# Shares of the time: model_open 1/2 (the fastest harness and the largest attack surface: every
# byte of a model file), session_options 1/4, push_frame 1/4 (its frames are the slowest).
# Builds like scripts/ci_fuzz.sh (clang, ASan + UBSan + libFuzzer, build/fuzz). Any crash, leak,
# timeout or out-of-memory stops the campaign with the input in build/fuzz/artifacts/. Slow units
# (libFuzzer's slow-unit-*: an input that took over 10 s, which a loaded or paused machine makes
# of any input) are counted in the table, not failures: -timeout=30 is the hang check. The figures
# (executions, edges and features covered, crashes) go to build/fuzz/campaign.md, one table row per
# harness, with the date, the machine and the commit.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
hours=${1:?usage: $0 HOURS}
jobs=${DVO_JOBS:-$(nproc)}
dir=${DVO_FUZZ_BUILD_DIR:-$root/build/fuzz}
all=(model_open session_options push_frame)
weights=(2 1 1)  # model_open 1/2, the others 1/4 each
harnesses=() shares=()
for i in "${!all[@]}"; do
  if [ $# -le 1 ] || printf '%s\n' "${@:2}" | grep -qx "${all[$i]}"; then
    harnesses+=("${all[$i]}") shares+=("${weights[$i]}")
  fi
done
[ ${#harnesses[@]} -gt 0 ] || { echo "fuzz_campaign: no harness among: ${all[*]}" >&2; exit 2; }
weight_sum=0
for w in "${shares[@]}"; do weight_sum=$((weight_sum + w)); done

bash scripts/setup.sh
mkdir -p "$dir/artifacts"
CC=clang CXX=clang++ cmake -S "$root" -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DDVO_BUILD_TOOLS=OFF -DDVO_FUZZ=ON -DDVO_SANITIZE=address,undefined -DDVO_ALLOC_COUNTER=OFF \
  > "$dir.configure.log" 2>&1 || { cat "$dir.configure.log"; exit 1; }
nice cmake --build "$dir" -j "$jobs" --target "${harnesses[@]/#/fuzz_}"

export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:strict_string_checks=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
total_seconds=$(awk -v h="$hours" 'BEGIN { printf "%d", h * 3600 }')
report="$dir/campaign.md"
{
  echo "| harness | seconds | executions | edges (cov) | features (ft) | corpus | crashes | slow units |"
  echo "|---|---:|---:|---:|---:|---:|---:|---:|"
} > "$report.rows"

for i in "${!harnesses[@]}"; do
  h=${harnesses[$i]}
  seconds=$((total_seconds * shares[i] / weight_sum))
  work="$dir/work/$h"
  mkdir -p "$work"
  log="$dir/campaign-$h.log"
  echo "fuzz_campaign: fuzz_$h for ${seconds} s on $jobs processes"
  status=0
  nice "$dir/tests/fuzz_$h" -fork="$jobs" -max_total_time="$seconds" -timeout=30 -rss_limit_mb=3072 \
    -artifact_prefix="$dir/artifacts/$h-" "$work" "tests/fuzz/corpus/$h" > "$log" 2>&1 || status=$?
  # Fork mode's progress lines: "#EXECS: cov: N ft: N corp: N exec/s N oom/timeout/crash: a/b/c ...".
  last=$(grep -E '^#[0-9]+: cov:' "$log" | tail -1 || true)
  execs=$(sed -E 's/^#([0-9]+):.*/\1/' <<< "$last")
  cov=$(sed -E 's/.* cov: ([0-9]+) .*/\1/' <<< "$last")
  ft=$(sed -E 's/.* ft: ([0-9]+) .*/\1/' <<< "$last")
  corp=$(sed -E 's/.* corp: ([0-9]+) .*/\1/' <<< "$last")
  faults=$(sed -E 's|.* oom/timeout/crash: ([0-9/]+) .*|\1|' <<< "$last")
  slow=$(find "$dir/artifacts" -name "$h-slow-unit-*" | wc -l)
  echo "| fuzz_$h | $seconds | ${execs:-?} | ${cov:-?} | ${ft:-?} | ${corp:-?} | ${faults:-?} (oom/timeout/crash) | $slow |" \
    >> "$report.rows"
  echo "fuzz_campaign: fuzz_$h: ${last:-no progress line}"
  if [ "$status" -ne 0 ] || find "$dir/artifacts" -name "$h-*" ! -name "$h-slow-unit-*" | grep -q .; then
    echo "fuzz_campaign: fuzz_$h FAILED (exit $status); the end of its log ($log):"
    tail -60 "$log"
    exit 1
  fi
done

bash scripts/ci_fuzz.sh --merge
{
  echo "Fuzzing campaign of $(date -u +%Y-%m-%d), $(nproc) cores ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)),"
  echo "commit $(git rev-parse --short HEAD), ${hours} h (\`bash scripts/fuzz_campaign.sh $*\`):"
  echo
  cat "$report.rows"
  echo
  echo "Merged corpus: $(for h in "${harnesses[@]}"; do echo -n "$h $(ls "tests/fuzz/corpus/$h" | wc -l) inputs; "; done)$(cat tests/fuzz/corpus/*/* | wc -c) bytes."
} > "$report"
rm -f "$report.rows"
cat "$report"
