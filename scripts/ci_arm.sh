#!/usr/bin/env bash
# Arm CI (docs/DEPLOYMENT.md): cross-builds the runtime, kernels and C++ test suite for aarch64 with
# Debian's cross compiler and :arm64 multiarch libraries, then runs the suite under qemu-aarch64
# under three CPU models:
#   -cpu neoverse-n1  Armv8.2 with dotprod and fp16 arithmetic: AUTO picks arm_dotprod
#   -cpu cortex-a53   plain Armv8.0 (NEON only):                 AUTO picks arm_neon
#   -cpu max          every extension qemu has, I8MM among them: AUTO picks arm_i8mm
# Each run first prints what the dispatcher sees (deploy.platform_probe: CPU features, families
# in this build, the family picked) and checks it against the CPU model. The suite includes the
# firmware example and the installed-package consumer (find_package + pkg-config), cross-built and
# run under qemu too. The core is built with DVO_CORE_NO_EXCEPTIONS=ON here (the firmware
# configuration); the native suite (scripts/test.sh) covers the default build.
#
# What runs under emulation (the whole suite under both models took 30.6 min on the 2-core build
# machine, this selection 13 min including the build; docs/DEPLOYMENT.md has the figures):
#   - Never: the soak (label soak, a 300-frame stream in ctest; its 10,000-frame run is
#     scripts/ci_sanitizers.sh) and dvo_bench's smoke tests (label bench): timings under emulation
#     mean nothing, and tests/bench_tests.cmake starts dvo_bench through `cmake -P` without the
#     emulator, so they cannot run in a cross build. dvo_bench itself is still cross-built.
#   - Each piece of code once, under the weakest CPU model that runs it. qemu executes an
#     instruction the same way whatever -cpu says; the model only changes the feature bits the
#     dispatcher reads and which instructions are legal (a newer one traps: SIGILL). A test that
#     runs the same code under both models gives the same bits twice. So:
#       neoverse-n1: the whole suite except the arm_neon family tests (families.*/arm_neon*, run
#         under cortex-a53, where they also show Armv8.0 is enough), the arm_i8mm ones (run under
#         max, the one model with I8MM) and the large-shape sweeps
#         (LinearF32.ModelShapes, LinearF32.RowRangesBitIdentical, Conv.DptShapes) of the
#         reference and arm_dotprod families: arm_dotprod's fp32 Linear and convolution tables are
#         arm_neon's (the family table, kernels/dispatch.cc), swept under cortex-a53, and every arm_neon sweep
#         computes the reference family on the same shapes and checks each element against it.
#         arm_dotprod's own int8 / fp16 kernels (quant.*) run here.
#       cortex-a53: what depends on the CPU model: the probe, the runtime suite end to end with
#         AUTO = arm_neon (test_runtime: golden parity, token reuse, arena, threads), firmware.demo,
#         deploy.consumer, the reference kernels (kernels.*), the int8 / fp16 kernels (quant.*)
#         and every arm_neon family test, sweeps included. Not the reliability tests (label
#         reliability) or the self-check's (SelfCheck*), nor the reference / arm_dotprod / arm_i8mm
#         family tests: they run code the neoverse-n1 run ran (the golden models are fp32, whose tables
#         arm_dotprod and arm_neon share).
#       max: what only arm_i8mm runs: its family tests but the sweeps (its fp32 tables are
#         arm_neon's) and the int8 / fp16 kernels (quant.*: its smmla int8 Linear against the
#         reference, bit for bit; its fp16 kernel is arm_dotprod's).
#     The split applies when DVO_ARM_CPUS holds a neon and a dotprod CPU (the default); a single
#     model, or DVO_ARM_FULL=1, runs the whole suite (still without soak and bench) under each.
#
# Then the outputs of this build against the x86-64 build's: tools/dvo_dump_outputs runs 8 sample
# frames through the bundled model as fp32, fp16 and int8 files natively and under each CPU model,
# and tools/dvo_outputs.py compare checks each aarch64 stream against the x86-64 one within the
# precision's documented budget (section "aarch64 outputs against x86-64" below; needs the native
# build's packages, scripts/setup.sh; DVO_ARM_VS_X86=0 skips it).
#
# Installs its own packages (the cross toolchain is not part of scripts/setup.sh, which stays lean
# for the demo and the native tests). Idempotent; builds into build/aarch64 (DVO_ARM_BUILD_DIR).
# DVO_ARM_BUILD_ONLY=1 stops after the build (bench/arm/predict.sh uses it).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
t_start=$(date +%s)
build=${DVO_ARM_BUILD_DIR:-$root/build/aarch64}
jobs=${DVO_JOBS:-2}
cpus=${DVO_ARM_CPUS:-"neoverse-n1 cortex-a53 max"}
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive

elapsed() { echo "$(( $(date +%s) - t_start ))s"; }
say() { echo "ci_arm [$(elapsed)]: $*"; }

# ---- packages ----------------------------------------------------------------------------------
# Host: cross compiler, qemu, flatc (amd64, generates the schema header), the arch-independent
# headers of flatbuffers and cpuinfo. Target: :arm64 libraries. libcpuinfo-dev:arm64 cannot be
# co-installed with libcpuinfo-dev:amd64 on Debian 12 (both ship a differing
# /usr/lib/cmake/cpuinfo file): its runtime package libcpuinfo0:arm64 is enough, the toolchain file
# links libcpuinfo.so.0 directly. libgtest-dev:arm64 ships prebuilt libgtest.a / libgtest_main.a
# and their CMake config under /usr/lib/aarch64-linux-gnu.
host_pkgs=(cmake ninja-build pkg-config flatbuffers-compiler libflatbuffers-dev libcpuinfo-dev
           g++-aarch64-linux-gnu qemu-user)
arm_pkgs=(libflatbuffers-dev:arm64 libcpuinfo0:arm64 libgtest-dev:arm64)
installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
missing=()
for p in "${host_pkgs[@]}" "${arm_pkgs[@]}"; do installed "$p" || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  say "installing ${missing[*]}"
  if ! dpkg --print-foreign-architectures | grep -qx arm64; then
    $SUDO dpkg --add-architecture arm64
  fi
  $SUDO apt-get update -qq
  # Multi-Arch: same libraries must have one version on both architectures. Ask for the host's
  # versions first, so that adding :arm64 does not upgrade the host's libc or libstdc++; if the
  # mirror no longer has them, let apt pick (it then upgrades both architectures together).
  pins=()
  for p in libc6 libgcc-s1 libstdc++6 gcc-12-base; do
    v=$(dpkg-query -W -f='${Version}' "$p:amd64" 2>/dev/null || true)
    [ -n "$v" ] && ! installed "$p:arm64" && pins+=("$p:arm64=$v")
  done
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" "${pins[@]}" > /tmp/ci_arm_apt.log 2>&1 ||
    $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" > /tmp/ci_arm_apt.log 2>&1 || {
      cat /tmp/ci_arm_apt.log; exit 1; }
fi
say "packages present; $(aarch64-linux-gnu-g++ --version | head -1); $(qemu-aarch64 --version | head -1)"

# ---- cross build -------------------------------------------------------------------------------
cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_TOOLCHAIN_FILE="$root/toolchains/aarch64-linux-gnu.cmake" \
  -DDVO_BUILD_TOOLS=OFF -DDVO_CORE_NO_EXCEPTIONS=ON > "$build.configure.log" 2>&1 || {
  cat "$build.configure.log"; exit 1; }
t_build=$(date +%s)
nice cmake --build "$build" -j "$jobs"
say "aarch64 build done ($(( $(date +%s) - t_build ))s)"
[ "${DVO_ARM_BUILD_ONLY:-0}" = 1 ] && exit 0

# ---- the suite under each CPU model ------------------------------------------------------------
# Which family AUTO must pick on a CPU model: the Armv8.0 cores qemu models lack dotprod and fp16;
# of the models qemu 7.2 has, only max has I8MM.
kind_of() { case "$1" in cortex-a53|cortex-a57|cortex-a72) echo neon ;; max) echo i8mm ;; *) echo dotprod ;; esac; }
have_neon=0 have_dot=0
for cpu in $cpus; do
  case "$(kind_of "$cpu")" in neon) have_neon=1 ;; dotprod) have_dot=1 ;; esac
done
split=0
[ "${DVO_ARM_FULL:-0}" = 1 ] || [ "$have_neon$have_dot" != 11 ] || split=1
# The selection of the header, as ctest arguments in the array `sel` (the patterns match
# gtest_discover_tests' full names, which go on with "  # GetParam() = ...").
sweeps='(LinearF32[.](ModelShapes|RowRangesBitIdentical)|Conv[.]DptShapes)'
select_tests() {  # select_tests KIND
  if [ "$split" = 1 ] && [ "$1" = i8mm ]; then
    sel=(-LE 'soak|bench' -R '^families[.]Families/[^ ]*/arm_i8mm|^quant[.]' -E "^families[.]Families/$sweeps/")
  elif [ "$split" = 1 ] && [ "$1" = dotprod ]; then
    sel=(-LE 'soak|bench' -E "^families[.]Families/[^ ]*/(arm_neon|arm_i8mm)|^families[.]Families/$sweeps/(reference|arm_dotprod)")
  elif [ "$split" = 1 ]; then
    sel=(-LE 'soak|bench|reliability' -E '^SelfCheck|^families[.]Families/[^ ]*/(reference|arm_dotprod|arm_i8mm)')
  else
    sel=(-LE 'soak|bench')
  fi
}
status=0
summary=()
declare -A picked   # CPU model -> the family AUTO picked (the probe)
for cpu in $cpus; do
  say "=== qemu-aarch64 -cpu $cpu"
  # The probe through ctest, so that it runs under exactly the emulator the suite uses.
  probe=$(QEMU_CPU=$cpu ctest --test-dir "$build" -R '^deploy[.]platform_probe$' -V 2>&1 |
          sed -n 's/^[0-9]*: \(platform: .*\)$/\1/p' || true)
  [ -n "$probe" ] || { echo "ci_arm: FAIL: deploy.platform_probe printed nothing under -cpu $cpu"; status=1; }
  echo "$probe" | sed "s|^|  [$cpu] |"
  feat() { echo "$probe" | grep -o " $1=[01]" | cut -d= -f2; }
  family=$(echo "$probe" | sed -n 's/^platform: best_family=//p')
  families=$(echo "$probe" | sed -n 's/^platform: families that run here://p')
  kind=$(kind_of "$cpu")
  case "$kind" in
    neon) want_dot=0 want_i8mm=0 want_family=arm_neon ;;
    i8mm) want_dot=1 want_i8mm=1 want_family=arm_i8mm ;;
    *) want_dot=1 want_i8mm=0 want_family=arm_dotprod ;;
  esac
  if [ "$(feat neon)" != 1 ] || [ "$(feat dotprod)" != "$want_dot" ] || [ "$(feat fp16_arith)" != "$want_dot" ] ||
     [ "$(feat i8mm)" != "$want_i8mm" ]; then
    echo "ci_arm: FAIL: -cpu $cpu: the dispatcher sees neon=$(feat neon) dotprod=$(feat dotprod)" \
         "fp16_arith=$(feat fp16_arith) i8mm=$(feat i8mm), expected neon=1 dotprod=$want_dot" \
         "fp16_arith=$want_dot i8mm=$want_i8mm"
    status=1
  fi
  if [[ " $families " == *" $want_family "* ]]; then
    [ "$family" = "$want_family" ] || {
      echo "ci_arm: FAIL: -cpu $cpu picked $family, expected $want_family"; status=1; }
  else
    # The family's kernels are not in this build (placeholder tables): the reference runs.
    echo "ci_arm: NOTE: -cpu $cpu: $want_family kernels are not in this build, the suite runs on $family"
  fi
  [ "$want_dot" = 1 ] || [[ " $families " != *" arm_dotprod "* ]] || {
    echo "ci_arm: FAIL: -cpu $cpu lists arm_dotprod without dotprod"; status=1; }
  [ "$want_i8mm" = 1 ] || [[ " $families " != *" arm_i8mm "* ]] || {
    echo "ci_arm: FAIL: -cpu $cpu lists arm_i8mm without I8MM"; status=1; }

  log=$build/ctest_$cpu.log
  t_run=$(date +%s)
  select_tests "$kind"
  n_sel=$(ctest --test-dir "$build" -N "${sel[@]}" | sed -n 's/^Total Tests: //p')
  say "-cpu $cpu: $n_sel tests: ctest ${sel[*]}"
  # DVO_TEST_EMULATOR: VmRSS is qemu's, not the test's (ManySessions checks the heap's counts alone).
  if ! QEMU_CPU=$cpu DVO_TEST_EMULATOR=qemu-aarch64 ctest --test-dir "$build" -j "$jobs" "${sel[@]}" --timeout 600 \
      --output-on-failure > "$log" 2>&1; then
    status=1
    grep -a -A40 -E "\*\*\*Failed|\*\*\*Timeout|Exception" "$log" | head -200 || true
  fi
  line=$(grep -aE "tests passed|tests failed" "$log" | tail -1)
  # gtest's skips (a family this CPU cannot run) are not passes: count them apart.
  skipped=$(grep -ac "(Skipped)\$" "$log" || true)
  t_cpu=$(( $(date +%s) - t_run ))
  say "-cpu $cpu, kernels $family: $line, $skipped skipped (${t_cpu}s)"
  summary+=("-cpu $cpu: kernels $family: $line, $skipped skipped; ${t_cpu}s")
  picked[$cpu]=$family
done

# ---- aarch64 outputs against x86-64 ------------------------------------------------------------
# tools/dvo_dump_outputs runs the same frames (the first DVO_ARM_VS_X86_FRAMES of
# data/sample_stream, 160x128) through the bundled model as fp32, fp16 and int8 files, once in the
# native x86-64 build (DVO_NATIVE_BUILD_DIR, default build/; configured like scripts/build.sh when
# absent, so it needs scripts/setup.sh's packages) and, under qemu, in this build per CPU model,
# each on the family AUTO picks there. tools/dvo_outputs.py compare checks every aarch64 stream
# against the x86-64 one within the precision's documented budget (fp32: relative L2 <= 1e-4;
# fp16: depth AbsRel, pose6 relative L2 <= 1e-3; int8: depth AbsRel <= 0.01, rotation <= 0.05 deg,
# translation direction <= 1 deg). DVO_ARM_VS_X86=0 skips it.
if [ "${DVO_ARM_VS_X86:-1}" = 1 ]; then
  t_vs=$(date +%s)
  native=${DVO_NATIVE_BUILD_DIR:-$root/build}
  vs=$build/outputs_vs_x86
  nframes=${DVO_ARM_VS_X86_FRAMES:-8}
  precisions="fp32 fp16 int8"
  py=/usr/bin/python3
  vs_ok=1
  if [ ! -f "$native/CMakeCache.txt" ]; then
    say "configuring the native build in $native (for the x86-64 side)"
    cmake -S "$root" -B "$native" -G Ninja -DCMAKE_BUILD_TYPE=Release > "$native.configure.log" 2>&1 || {
      cat "$native.configure.log"; vs_ok=0; }
  fi
  if [ "$vs_ok" = 1 ] && ! nice cmake --build "$native" -j "$jobs" --target dvo_dump_outputs > "$vs.native_build.log" 2>&1; then
    tail -40 "$vs.native_build.log"; vs_ok=0
  fi
  rm -rf "$vs"; mkdir -p "$vs"
  if [ "$vs_ok" = 1 ]; then
    # The model files: fp32 is the bundled one; fp16 / int8 converted from its checkpoint
    # (scripts/make_zoo.sh's, the one tests/python/test_quantize.py measures; default recipe).
    cp "$root/models/zoo/crocodvo-small-dpt-ad.dvo" "$vs/fp32.dvo"
    { $py "$root/scripts/make_random_checkpoint.py" --config crocodvo-small --variant dvo+dpt+ad --seed 1 \
          -o "$vs/crocodvo-small-dpt-ad.pth" &&
      "$root/converter/dvo_convert" "$vs/crocodvo-small-dpt-ad.pth" -o "$vs/fp16.dvo" --precision fp16 --quiet &&
      "$root/converter/dvo_convert" "$vs/crocodvo-small-dpt-ad.pth" -o "$vs/int8.dvo" --precision int8 --quiet &&
      $py "$root/tools/dvo_outputs.py" frames "$root/data/sample_stream" -n "$nframes" -o "$vs/frames.bin"
    } > "$vs/prepare.log" 2>&1 || { cat "$vs/prepare.log"; vs_ok=0; }
  fi
  if [ "$vs_ok" = 1 ]; then
    for prec in $precisions; do
      "$native/tools/dvo_dump_outputs" "$vs/$prec.dvo" "$vs/frames.bin" "$vs/x86_64_$prec.bin" > "$vs/x86_64_$prec.log" 2>&1 || {
        cat "$vs/x86_64_$prec.log"; vs_ok=0; }
      say "x86-64 $prec: $(head -1 "$vs/x86_64_$prec.log" | sed 's/^dvo_dump_outputs: //')"
    done
  fi
  if [ "$vs_ok" = 1 ]; then
    for cpu in $cpus; do
      for prec in $precisions; do
        # The emulator command of toolchains/aarch64-linux-gnu.cmake (multiarch mode).
        if ! QEMU_CPU=$cpu qemu-aarch64 -L /usr/aarch64-linux-gnu -E LD_LIBRARY_PATH=/usr/aarch64-linux-gnu/lib \
             "$build/tools/dvo_dump_outputs" "$vs/$prec.dvo" "$vs/frames.bin" "$vs/${cpu}_$prec.bin" > "$vs/${cpu}_$prec.log" 2>&1; then
          cat "$vs/${cpu}_$prec.log"; status=1
          summary+=("-cpu $cpu vs x86-64, $prec: dvo_dump_outputs FAILED"); continue
        fi
        say "-cpu $cpu $prec: $(head -1 "$vs/${cpu}_$prec.log" | sed 's/^dvo_dump_outputs: //')"
        fam=$(sed -n 's/^dvo_dump_outputs: .*, kernels \([a-z0-9_]*\),.*/\1/p' "$vs/${cpu}_$prec.log")
        [ "$fam" = "${picked[$cpu]}" ] || {
          echo "ci_arm: FAIL: -cpu $cpu: dvo_dump_outputs ran $fam, the suite's AUTO picked ${picked[$cpu]}"; status=1; }
        x86fam=$(sed -n 's/^dvo_dump_outputs: .*, kernels \([a-z0-9_]*\),.*/\1/p' "$vs/x86_64_$prec.log")
        if $py "$root/tools/dvo_outputs.py" compare --precision "$prec" --label "-cpu $cpu $fam vs x86-64 $x86fam" \
             "$vs/x86_64_$prec.bin" "$vs/${cpu}_$prec.bin" > "$vs/compare_${cpu}_$prec.log" 2>&1; then
          verdict=pass
        else
          verdict=FAIL; status=1
        fi
        sed 's/^dvo_outputs: /  /' "$vs/compare_${cpu}_$prec.log"
        worst=$(sed -n 's/.*frames: worst //p' "$vs/compare_${cpu}_$prec.log")
        summary+=("-cpu $cpu vs x86-64, $prec ($fam vs $x86fam, $nframes frames): $verdict; worst $worst")
      done
    done
    say "aarch64 vs x86-64 outputs done ($(( $(date +%s) - t_vs ))s)"
  else
    echo "ci_arm: FAIL: the x86-64 side of the aarch64 vs x86-64 comparison could not be prepared"
    status=1
  fi
fi

# ---- the instruction counter of the Arm speed prediction (bench/arm/predict.py) ------------------
# Its QEMU plugin on aarch64 loops of known length, per stage and thread (docs/DEPLOYMENT.md,
# "Arm speed"; a few seconds).
if /usr/bin/python3 -m pytest -q -p no:cacheprovider "$root/tests/arm/test_tb_profile.py"; then
  summary+=("instruction counter (tests/arm/test_tb_profile.py): pass")
else
  summary+=("instruction counter (tests/arm/test_tb_profile.py): FAILED"); status=1
fi

# ---- what ships --------------------------------------------------------------------------------
so=$(readlink -f "$build/runtime/dist/libdvo.so")
aarch64-linux-gnu-strip --strip-unneeded -o "$build/libdvo.so.stripped" "$so"
# --strip-unneeded keeps every symbol a relocation or a link needs: the archive stays linkable.
aarch64-linux-gnu-strip --strip-unneeded -o "$build/libdvo.a.stripped" "$build/runtime/dist/libdvo.a"
say "aarch64 libdvo.so stripped: $(stat -c %s "$build/libdvo.so.stripped") bytes;" \
    "libdvo.a stripped: $(stat -c %s "$build/libdvo.a.stripped") bytes;" \
    "NEEDED: $(aarch64-linux-gnu-readelf -d "$so" | sed -n 's/.*Shared library: \[\(.*\)\]/\1/p' | tr '\n' ' ')"

for s in "${summary[@]}"; do echo "ci_arm: $s"; done
if [ "$status" -ne 0 ]; then
  echo "ci_arm: FAILED ($(elapsed))"
  exit 1
fi
echo "ci_arm: all aarch64 tests passed under qemu ($(elapsed))"
