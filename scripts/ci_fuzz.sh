#!/usr/bin/env bash
# Builds the libFuzzer harnesses (tests/fuzz: clang, ASan + UBSan + libFuzzer, build/fuzz) and
# runs the three at once, each on its committed corpus (tests/fuzz/corpus/NAME), for a fixed time.
#
#   bash scripts/ci_fuzz.sh                 # CI: 60 s each (DVO_FUZZ_SECONDS)
#   bash scripts/ci_fuzz.sh --long 900      # longer run; the golden models join the seeds
#   bash scripts/ci_fuzz.sh --merge         # minimise corpus + last run's findings into the corpus
#
# New inputs go to build/fuzz/work/NAME (the committed corpus is only read). Inputs named
# regress-* in the corpus reproduce crashes fuzzing found (each has a unit test too); --merge
# keeps them by name. A crash, leak, timeout (> 30 s for one input) or out-of-memory stops the
# run: the input is written to build/fuzz/artifacts/ and the script fails. Each harness's last
# status line (executions, cov, ft, corpus) is printed at the end.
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
harnesses=(model_open push_frame session_options)
t0=$(date +%s)
mkdir -p "$dir"
CC=clang CXX=clang++ cmake -S "$root" -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DDVO_BUILD_TOOLS=OFF -DDVO_FUZZ=ON -DDVO_SANITIZE=address,undefined -DDVO_ALLOC_COUNTER=OFF \
  > "$dir.configure.log" 2>&1 || { cat "$dir.configure.log"; exit 1; }
nice cmake --build "$dir" -j "${DVO_JOBS:-2}" --target fuzz_model_open fuzz_push_frame fuzz_session_options
t1=$(date +%s)
echo "ci_fuzz: harnesses built in $((t1 - t0)) s"

export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:strict_string_checks=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}

if [ "$mode" = merge ]; then
  # Fresh seeds (micro models, truncated and bit-flipped copies, frame inputs) join the merge.
  /usr/bin/python3 tests/fuzz/make_seeds.py "$dir/seeds"
  # The committed corpus stays well under 1 MB (a full merge of a long run's model_open findings
  # is about 6 MB: most inputs are whole models of 15-60 KB that differ in a few bytes).
  #   kept by name: regress-* (what fuzzing once crashed on) and, for model_open, the micro models
  #     (*.dvo): they go in first, whatever their coverage.
  #   model_open: then inputs cut to 8 KiB (preamble, metadata and the first tensors, which the
  #     harness's size fix-ups still open) that reach an edge nothing before reached
  #     (-use_counters=0: edges, not hit counts). On the first long run this kept 94% of the edges
  #     of the full merge (2120 of 2264) in 0.55 MB; the rest needs whole models, 1.7 MB more.
  #   push_frame: inputs are a header and a few hundred pixel bytes; merged on every feature.
  for h in "${harnesses[@]}"; do
    corpus="tests/fuzz/corpus/$h"
    fresh="$dir/merged/$h"
    rm -rf "$fresh" && mkdir -p "$fresh" "$corpus" "$dir/work/$h"
    extra=()
    [ -d "$dir/seeds/$h" ] && extra+=("$dir/seeds/$h")
    keep=(-name 'regress-*')
    merge_args=(-max_len=65536)
    if [ "$h" = model_open ]; then
      keep+=(-o -name '*.dvo')
      merge_args=(-max_len=8192 -use_counters=0)
    fi
    for d in "$corpus" "${extra[@]}"; do
      find "$d" -maxdepth 1 -type f \( "${keep[@]}" \) -exec cp {} "$fresh"/ \;
    done
    "$dir/tests/fuzz_$h" -merge=1 -timeout=30 "${merge_args[@]}" "$fresh" "$corpus" "$dir/work/$h" "${extra[@]}" \
      > "$dir/merge-$h.log" 2>&1 || { tail -20 "$dir/merge-$h.log"; exit 1; }
    grep -E "MERGE-OUTER: [0-9]+ new files" "$dir/merge-$h.log" || true
    rm -rf "$corpus" && mkdir -p "$corpus" && cp "$fresh"/* "$corpus"/
    echo "ci_fuzz: $h corpus: $(ls "$corpus" | wc -l) inputs, $(cat "$corpus"/* | wc -c) bytes"
  done
  total=$(cat tests/fuzz/corpus/*/* | wc -c)
  if [ "$total" -gt 1200000 ]; then
    # The budget is a decision for whoever commits: say so rather than commit a bigger corpus.
    echo "ci_fuzz: the merged corpus is $total bytes, over its 1,200,000-byte budget (docs/RELIABILITY.md):"
    echo "ci_fuzz: lower model_open's -max_len above, or restore the committed corpus (git checkout)"
    exit 1
  fi
  echo "ci_fuzz: corpus $total bytes in all"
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
  # tail -1: a crashing run prints its final stats twice (sanitizer death callback, crash handler).
  execs=$(grep -E '^stat::number_of_executed_units' "$dir/$h.log" | tail -1 | awk '{print $2}' || true)
  echo "ci_fuzz: fuzz_$h ${seconds} s: ${execs:-?} executions; ${done_line:-no DONE line}"
done
echo "ci_fuzz: done in $(($(date +%s) - t0)) s"
exit $status
