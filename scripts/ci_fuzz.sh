#!/usr/bin/env bash
# Builds the libFuzzer harnesses (tests/fuzz: clang, ASan + UBSan + libFuzzer, build/fuzz) and
# runs both at once, each on its committed corpus (tests/fuzz/corpus/NAME), for a fixed time.
#
#   bash scripts/ci_fuzz.sh                 # CI: 60 s each (DVO_FUZZ_SECONDS)
#   bash scripts/ci_fuzz.sh --long 900      # longer run; the golden models join the seeds
#   bash scripts/ci_fuzz.sh --merge         # minimise corpus + last run's findings into the corpus
#
# New inputs go to build/fuzz/work/NAME (the committed corpus is only read). A crash, leak,
# timeout (> 30 s for one input) or out-of-memory stops the run: the input is written to
# build/fuzz/artifacts/ and the script fails. Each harness's last status line (executions,
# cov, ft, corpus) is printed at the end.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
mode=short
seconds=${DVO_FUZZ_SECONDS:-60}
case "${1:-}" in
  --long) mode=long; seconds=${2:-900} ;;
  --merge) mode=merge ;;
  "") ;;
  *) echo "usage: $0 [--long SECONDS | --merge]"; exit 2 ;;
esac

bash scripts/setup.sh
dir=${DVO_FUZZ_BUILD_DIR:-$root/build/fuzz}
harnesses=(model_open push_frame)
t0=$(date +%s)
mkdir -p "$dir"
CC=clang CXX=clang++ cmake -S "$root" -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DDVO_BUILD_TOOLS=OFF -DDVO_FUZZ=ON -DDVO_SANITIZE=address,undefined -DDVO_ALLOC_COUNTER=OFF \
  > "$dir.configure.log" 2>&1 || { cat "$dir.configure.log"; exit 1; }
nice cmake --build "$dir" -j "${DVO_JOBS:-2}" --target fuzz_model_open fuzz_push_frame
t1=$(date +%s)
echo "ci_fuzz: harnesses built in $((t1 - t0)) s"

export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:strict_string_checks=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}

if [ "$mode" = merge ]; then
  # Fresh seeds (micro models, truncated and bit-flipped copies, frame inputs) join the merge.
  /usr/bin/python3 tests/fuzz/make_seeds.py "$dir/seeds"
  for h in "${harnesses[@]}"; do
    corpus="tests/fuzz/corpus/$h"
    fresh="$dir/merged/$h"
    rm -rf "$fresh" && mkdir -p "$fresh" "$corpus" "$dir/work/$h"
    extra=()
    [ -d "$dir/seeds/$h" ] && extra+=("$dir/seeds/$h")
    # Inputs up to 64 KiB only: the committed corpus stays well under 1 MB.
    "$dir/tests/fuzz_$h" -merge=1 -timeout=30 -max_len=65536 "$fresh" "$corpus" "$dir/work/$h" "${extra[@]}" \
      > "$dir/merge-$h.log" 2>&1 || { tail -20 "$dir/merge-$h.log"; exit 1; }
    grep -E "MERGE-OUTER: [0-9]+ new files" "$dir/merge-$h.log" || true
    rm -rf "$corpus" && mkdir -p "$corpus" && cp "$fresh"/* "$corpus"/
    echo "ci_fuzz: $h corpus: $(ls "$corpus" | wc -l) inputs, $(du -sk "$corpus" | cut -f1) KiB"
  done
  exit 0
fi

mkdir -p "$dir/artifacts"
pids=()
for h in "${harnesses[@]}"; do
  work="$dir/work/$h"
  mkdir -p "$work"
  seeds=("tests/fuzz/corpus/$h")
  args=(-max_total_time="$seconds" -timeout=30 -rss_limit_mb=3072 -print_final_stats=1
        -artifact_prefix="$dir/artifacts/$h-")
  if [ "$mode" = long ]; then
    # The golden models (300-390 KB) as extra seeds, and room for inputs that size.
    gold="$dir/seeds-golden"
    mkdir -p "$gold"
    for m in tests/golden/*/model.dvo; do cp "$m" "$gold/$(basename "$(dirname "$m")").dvo"; done
    [ "$h" = model_open ] && seeds+=("$gold") && args+=(-max_len=400000)
  fi
  nice "$dir/tests/fuzz_$h" "${args[@]}" "$work" "${seeds[@]}" > "$dir/$h.log" 2>&1 &
  pids+=($!)
done
status=0
for i in "${!pids[@]}"; do
  if ! wait "${pids[$i]}"; then
    status=1
    echo "ci_fuzz: fuzz_${harnesses[$i]} FAILED; the end of its log ($dir/${harnesses[$i]}.log):"
    tail -60 "$dir/${harnesses[$i]}.log"
  fi
done
for h in "${harnesses[@]}"; do
  done_line=$(grep -E '^#[0-9]+[[:space:]]+DONE' "$dir/$h.log" | tail -1 || true)
  execs=$(grep -E '^stat::number_of_executed_units' "$dir/$h.log" | awk '{print $2}' || true)
  echo "ci_fuzz: fuzz_$h ${seconds} s: ${execs:-?} executions; ${done_line:-no DONE line}"
done
echo "ci_fuzz: done in $(($(date +%s) - t0)) s"
exit $status
