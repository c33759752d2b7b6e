#!/usr/bin/env bash
# The C++ test suite under AddressSanitizer + UndefinedBehaviorSanitizer (build/asan) and
# ThreadSanitizer (build/tsan), with clang, then the 10,000-frame soak on the Release build
# (build/, as scripts/build.sh makes it). docs/RELIABILITY.md says what each covers.
#
#   bash scripts/ci_sanitizers.sh            # all three
#   DVO_SANITIZERS="asan" bash scripts/ci_sanitizers.sh   # a subset: asan, tsan, soak
#   DVO_SANITIZER_BUILD_DIR=DIR DVO_BUILD_DIR=REL bash scripts/ci_sanitizers.sh
#       # the asan and tsan builds in DIR/asan and DIR/tsan, the soak's Release build in REL
#       # (both default to build/): separate trees for runs side by side
#
# Sanitizer builds set DVO_ALLOC_COUNTER=OFF: test_runtime then counts allocations through the
# sanitizer's allocator hooks instead of interposing malloc (which would fight the sanitizer).
# Any sanitizer report fails the run (halt_on_error, -fno-sanitize-recover=all).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh
jobs=${DVO_JOBS:-2}
which=${DVO_SANITIZERS:-asan tsan soak}
start_all=$(date +%s)

export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1:strict_string_checks=1:detect_stack_use_after_return=1:check_initialization_order=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
export TSAN_OPTIONS=${TSAN_OPTIONS:-halt_on_error=1:second_deadlock_stack=1}

# TSan of LLVM 14 cannot map its shadow with the kernel's high-entropy ASLR (vm.mmap_rnd_bits
# 32 on recent kernels): run the tests without address randomisation when setarch allows.
no_aslr=()
if setarch "$(uname -m)" -R true 2>/dev/null; then no_aslr=(setarch "$(uname -m)" -R); fi

sanitizer_root=${DVO_SANITIZER_BUILD_DIR:-$root/build}
release_build=${DVO_BUILD_DIR:-$root/build}

configure_and_test() {  # name, sanitizers, soak frames, extra ctest args...
  local name=$1 sanitize=$2 soak_frames=$3
  shift 3
  local dir="$sanitizer_root/$name" t0
  t0=$(date +%s)
  mkdir -p "$dir"
  CC=clang CXX=clang++ cmake -S "$root" -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DDVO_BUILD_TOOLS=OFF -DDVO_SANITIZE="$sanitize" -DDVO_ALLOC_COUNTER=OFF \
    -DDVO_SOAK_FRAMES="$soak_frames" > "$dir.configure.log" 2>&1 || { cat "$dir.configure.log"; exit 1; }
  # Explicit checks: the caller's `||` turns off set -e inside this function.
  nice cmake --build "$dir" -j "$jobs" || { echo "ci_sanitizers: $name build FAILED"; return 1; }
  local t1 rc=0
  t1=$(date +%s)
  if [ "$name" = asan ]; then
    # The soak checks VmRSS, and ASan's detect_stack_use_after_return grows it with no allocation
    # at all: instrumented frames live on per-thread fake stacks whose slots are handed out
    # round-robin, so their pages are touched a few at a time (+216 KiB over the 2,000 frames here,
    # against the soak's 256 KiB limit). The soak runs without it; every other test keeps it,
    # and they run the same frame code.
    (cd "$dir" && "${no_aslr[@]}" ctest --output-on-failure -j "$jobs" --timeout 1200 -LE soak "$@") || rc=$?
    (cd "$dir" && ASAN_OPTIONS="$ASAN_OPTIONS:detect_stack_use_after_return=0" \
       "${no_aslr[@]}" ctest --output-on-failure --timeout 1200 -L soak "$@") || rc=$?
  else
    (cd "$dir" && "${no_aslr[@]}" ctest --output-on-failure -j "$jobs" --timeout 1200 "$@") || rc=$?
  fi
  # The times are printed for a failing part too: CI logs then show where the minutes went.
  echo "ci_sanitizers: $name ($sanitize) built in $((t1 - t0)) s, tests ran in $(($(date +%s) - t1)) s$([ $rc -eq 0 ] || echo ": FAILED")"
  return $rc
}

release_soak() {
  local t0 rc=0
  t0=$(date +%s)
  [ -x "$release_build/tests/test_soak" ] || DVO_BUILD_DIR="$release_build" bash scripts/build.sh || return 1
  nice cmake --build "$release_build" -j "$jobs" --target test_soak || return 1
  DVO_SOAK_FRAMES=${DVO_SOAK_FRAMES:-10000} "$release_build/tests/test_soak" || rc=$?
  echo "ci_sanitizers: soak ran in $(($(date +%s) - t0)) s$([ $rc -eq 0 ] || echo ": FAILED")"
  return $rc
}

# Soak frames under the sanitizers (the ctest run of test_soak; the Release soak is 10,000): the
# memory check samples every 100 frames from frame 100 on, and resets come at frame 500, 1500, ...
# ASan (7-26 ms a frame on 2 cores, by load): 2,000 frames, 20 samples and two resets. TSan
# (77-200 ms a frame): 200 frames, the least that still compares two samples.
# test_faults' ManySessions runs its full 1,000 sessions in both (ASan 10 s, TSan 32 s on 2 loaded
# cores); DVO_FAULT_SESSIONS in CMake lowers it for a slower machine.
# Every part runs even when an earlier one failed, so one CI log shows all failures.
failed=""
for w in $which; do
  case "$w" in
    asan) configure_and_test asan address,undefined 2000 || failed="$failed asan" ;;
    tsan) configure_and_test tsan thread 200 || failed="$failed tsan" ;;
    soak) release_soak || failed="$failed soak" ;;
    *) echo "ci_sanitizers: unknown part '$w' (asan, tsan, soak)"; exit 2 ;;
  esac
done
echo "ci_sanitizers: done in $(($(date +%s) - start_all)) s${failed:+; FAILED:$failed}"
[ -z "$failed" ]
