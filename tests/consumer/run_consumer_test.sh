#!/usr/bin/env bash
# Test deploy.consumer (tests/firmware_tests.cmake): the installed package, used from outside.
#   1. cmake --install the build tree's `dvo` component into a scratch prefix; check its files,
#      that libdvo.so exports the C API and nothing else, and that libdvo.a carries the kernels.
#   2. tests/consumer with find_package(dvo): consumer_shared (dvo::dvo), consumer_static
#      (dvo::dvo_static).
#   3. the same consumer.c with pkg-config: dvo.pc (shared) and dvo-static.pc (archive).
#   4. examples/firmware standalone against the installed libdvo.a.
#   5. every binary run on a golden model (through the emulator in a cross build).
# Cross builds (scripts/ci_arm.sh) pass their toolchain file and emulator; nothing else differs.
#
# A cross build against a vendor sysroot (DVO_SYSROOT) also passes --sysroot: the outside projects
# then use the same root (toolchain mode, libraries, the compiler's --sysroot) as the runtime did.
#
# usage: run_consumer_test.sh --build DIR --work DIR --root REPO --cc CC --nm NM --generator GEN
#                             [--toolchain FILE] [--emulator "qemu-aarch64 -L ..."] [--sysroot DIR]
set -euo pipefail

toolchain="" emulator="" generator="" sysroot=""
while [ $# -gt 0 ]; do
  case "$1" in
    --build) build=$2 ;;
    --work) work=$2 ;;
    --root) root=$2 ;;
    --cc) cc=$2 ;;
    --nm) nm=$2 ;;
    --generator) generator=$2 ;;
    --toolchain) toolchain=$2 ;;
    --emulator) emulator=$2 ;;
    --sysroot) sysroot=$2 ;;
    *) echo "run_consumer_test.sh: unknown argument $1" >&2; exit 2 ;;
  esac
  shift 2
done
# shellcheck disable=SC2206
emu=($emulator)  # word-split on purpose: "qemu-aarch64 -L /usr/aarch64-linux-gnu ..."

fail() { echo "deploy.consumer: FAIL: $*"; exit 1; }
step() { echo "deploy.consumer: $*"; }

rm -rf "$work"
mkdir -p "$work"
prefix=$work/prefix

# ---- 1. install --------------------------------------------------------------------------------
cmake --install "$build" --prefix "$prefix" --component dvo > "$work/install.log" || {
  cat "$work/install.log"; fail "cmake --install"; }
libdir=$(dirname "$(find "$prefix" -name libdvo.a | head -1)")
[ -n "$libdir" ] && [ -d "$libdir" ] || fail "libdvo.a not installed"
for f in "$prefix/include/dvo/dvo.h" "$libdir/libdvo.a" "$libdir/libdvo.so" "$libdir/cmake/dvo/dvoConfig.cmake" \
         "$libdir/cmake/dvo/dvoConfigVersion.cmake" "$libdir/pkgconfig/dvo.pc" "$libdir/pkgconfig/dvo-static.pc"; do
  [ -e "$f" ] || fail "missing $f"
done
step "installed: $(cd "$prefix" && find . -type f -o -type l | sort | tr '\n' ' ')"

exported=$("$nm" -D --defined-only "$libdir/libdvo.so" | awk '{print $NF}')
n_exported=$(echo "$exported" | grep -c . || true)
others=$(echo "$exported" | grep -v '^dvo_' || true)
[ -z "$others" ] || fail "libdvo.so exports more than the C API: $(echo "$others" | head -5 | tr '\n' ' ')"
[ "$n_exported" -ge 10 ] || fail "libdvo.so exports only $n_exported symbols"
step "libdvo.so exports $n_exported symbols, all dvo_*"
"$nm" --defined-only "$libdir/libdvo.a" > "$work/libdvo.a.nm" 2>/dev/null || true
grep -q ' T .*kernels.*pack_linear' "$work/libdvo.a.nm" ||
  fail "libdvo.a does not carry the kernels (no dvo::kernels::pack_linear)"
step "libdvo.a carries the runtime and the kernels"

golden=$root/tests/golden
run_args=("$golden/dvo-cosine/model.dvo" "$golden/dvo-cosine/expected.bin"
          "$golden/frames/frame_000.rgb" "$golden/frames/frame_001.rgb" "$golden/frames/frame_002.rgb")
run() {  # run NAME BINARY ARGS...: the binary must print "PASS"
  local name=$1; shift
  local out
  out=$("${emu[@]}" "$@" 2>&1) || { echo "$out"; fail "$name exited with an error"; }
  echo "$out" | sed "s|^|  [$name] |"
  echo "$out" | grep -q "PASS" || fail "$name did not pass"
}

cmake_args=(-DCMAKE_BUILD_TYPE=Release "-DCMAKE_PREFIX_PATH=$prefix")
[ -n "$generator" ] && cmake_args+=(-G "$generator")
[ -n "$toolchain" ] && cmake_args+=("-DCMAKE_TOOLCHAIN_FILE=$toolchain")
cc_args=()
if [ -n "$sysroot" ]; then
  # In sysroot mode the toolchain file confines package and library searches to the root
  # (CMAKE_FIND_ROOT_PATH_MODE_* ONLY); the scratch prefix lies outside it, so it becomes a root
  # of its own. A product would rather install into the sysroot.
  cmake_args+=("-DDVO_SYSROOT=$sysroot" "-DCMAKE_FIND_ROOT_PATH=$prefix")
  cc_args+=("--sysroot=$sysroot")
fi

# ---- 2. find_package(dvo) ------------------------------------------------------------------------
cmake -S "$root/tests/consumer" -B "$work/cmake" "${cmake_args[@]}" > "$work/cmake.log" 2>&1 || {
  cat "$work/cmake.log"; fail "configuring tests/consumer"; }
cmake --build "$work/cmake" > "$work/cmake_build.log" 2>&1 || { cat "$work/cmake_build.log"; fail "building tests/consumer"; }
run find_package/dvo::dvo "$work/cmake/consumer_shared" "${run_args[@]}"
run find_package/dvo::dvo_static "$work/cmake/consumer_static" "${run_args[@]}"

# ---- 3. pkg-config -------------------------------------------------------------------------------
export PKG_CONFIG_LIBDIR=$libdir/pkgconfig PKG_CONFIG_PATH=""
pc_libdir=$(pkg-config --variable=libdir dvo)
# shellcheck disable=SC2046
"$cc" "${cc_args[@]}" -std=c99 -O2 -Wall "$root/tests/consumer/consumer.c" -o "$work/consumer_pc_shared" \
  $(pkg-config --cflags --libs dvo) -Wl,-rpath,"$pc_libdir" -lm || fail "building with pkg-config dvo"
# shellcheck disable=SC2046
"$cc" "${cc_args[@]}" -std=c99 -O2 -Wall "$root/tests/consumer/consumer.c" -o "$work/consumer_pc_static" \
  $(pkg-config --cflags --libs dvo-static) -lm || fail "building with pkg-config dvo-static"
run pkg-config/dvo "$work/consumer_pc_shared" "${run_args[@]}"
run pkg-config/dvo-static "$work/consumer_pc_static" "${run_args[@]}"
"$nm" -D "$work/consumer_pc_static" > "$work/consumer_pc_static.nm" 2>/dev/null || true
if grep -q 'dvo_session_push_frame' "$work/consumer_pc_static.nm"; then
  fail "consumer_pc_static links libdvo.so, not the archive"
fi

# ---- 4. the firmware example against the installed archive --------------------------------------
cmake -S "$root/examples/firmware" -B "$work/firmware" "${cmake_args[@]}" > "$work/firmware.log" 2>&1 || {
  cat "$work/firmware.log"; fail "configuring examples/firmware"; }
cmake --build "$work/firmware" > "$work/firmware_build.log" 2>&1 || {
  cat "$work/firmware_build.log"; fail "building examples/firmware"; }
run examples/firmware "$work/firmware/firmware_demo"

step "PASS"
