#!/usr/bin/env bash
# The whole test suite: installs what is needed, builds, runs the C++ tests (ctest) and the
# Python tests (pytest, Debian's /usr/bin/python3 with torch).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh
bash scripts/build.sh
status=0
(cd build && ctest --output-on-failure -j 2) || status=1
/usr/bin/python3 -m pytest -q tests/python || status=1
if [ "$status" -ne 0 ]; then
  echo "test.sh: FAILED"
  exit 1
fi
echo "test.sh: all C++ and Python tests passed"
