#!/usr/bin/env bash
# Configures and builds everything into build/ (Release, Ninja, 2 jobs by default).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
build=${DVO_BUILD_DIR:-$root/build}
jobs=${DVO_JOBS:-2}
cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release "$@" > "$build.configure.log" 2>&1 || {
  cat "$build.configure.log"; exit 1; }
cmake --build "$build" -j "$jobs"
