#!/usr/bin/env bash
# The peer comparison: dvo_bench, ONNX Runtime 1.30 (fp32 and int8) and PyTorch on the same
# randomised CroCo-DVO weights, in the same run, interleaved. docs/PERFORMANCE.md has the results.
#
#   bash bench/peers/run.sh                       # default: crocodvo-base dvo+dpt+ad 320x256, 3 rounds
#   bash bench/peers/run.sh --full                # 320x256 640x384 832x256 224x160 x (dvo, dvo+dpt+ad)
#   bash bench/peers/run.sh --config crocodvo-base --variant dvo+dpt+ad --res 320x256 [--res ...]
#        [--rounds 3] [--iters 1] [--warmup 1] [--threads 2] [--kernels NAME] [--workdir out/peers]
#        [--dvo-precisions fp32,fp16,int8] [--fresh] [--no-torch] [--no-ort-int8]
#
# Installs what it needs: the Debian packages (scripts/setup.sh, python3-onnx among them),
# onnxruntime-node 1.30.0 into bench/peers/node_modules (npm, --ignore-scripts: the CPU build is in
# the package), dvo_bench (scripts/build.sh) unless $DVO_BENCH points at one. Model files are
# cached in the work directory (out/peers by default): a second run skips making them.
# Results: WORKDIR/results.md (the markdown table, also printed) and WORKDIR/results.json
# (results_full.* for --full).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
peers="$root/bench/peers"
py=/usr/bin/python3

configs=() variants=() resolutions=() bench_args=() make_args=()
workdir="$root/out/peers"
full=0
while [ $# -gt 0 ]; do
  case "$1" in
    --config) configs+=("$2"); shift 2 ;;
    --variant) variants+=("$2"); shift 2 ;;
    --res) resolutions+=("$2"); shift 2 ;;
    --full) full=1; shift ;;
    --rounds|--iters|--warmup|--threads|--kernels|--dvo-precisions) bench_args+=("$1" "$2"); shift 2 ;;
    --no-torch|--no-ort-int8) bench_args+=("$1"); shift ;;
    --workdir) workdir="$2"; shift 2 ;;
    --fresh) make_args+=("--fresh"); shift ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d'; exit 0 ;;
    *) echo "run.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
if [ "$full" -eq 1 ]; then
  [ ${#variants[@]} -gt 0 ] || variants=(dvo dvo+dpt+ad)
  [ ${#resolutions[@]} -gt 0 ] || resolutions=(320x256 640x384 832x256 224x160)
fi
[ ${#configs[@]} -gt 0 ] || configs=(crocodvo-base)
[ ${#variants[@]} -gt 0 ] || variants=(dvo+dpt+ad)
[ ${#resolutions[@]} -gt 0 ] || resolutions=(320x256)

start=$(date +%s)
bash "$root/scripts/setup.sh"
if ! "$py" -c "import onnx" 2>/dev/null; then
  echo "run.sh: python3-onnx is missing (apt-get install python3-onnx)" >&2; exit 1
fi
if [ ! -f "$peers/node_modules/onnxruntime-node/package.json" ]; then
  echo "run.sh: installing onnxruntime-node 1.30.0 into bench/peers/node_modules"
  (cd "$peers" && npm install --ignore-scripts --no-package-lock --no-audit --no-fund) || {
    echo "run.sh: npm install onnxruntime-node failed (it needs the npm registry once)" >&2; exit 1; }
fi
dvo_bench=${DVO_BENCH:-$root/build/bench/dvo_bench}
if [ ! -x "$dvo_bench" ]; then
  bash "$root/scripts/build.sh"
  [ -x "$dvo_bench" ] || { echo "run.sh: $dvo_bench was not built (is add_subdirectory(bench) in CMakeLists.txt?)" >&2; exit 1; }
fi

margs=()
for c in "${configs[@]}"; do margs+=(--config "$c"); done
for v in "${variants[@]}"; do margs+=(--variant "$v"); done
for r in "${resolutions[@]}"; do margs+=(--res "$r"); done
mkdir -p "$workdir"
manifest="$workdir/manifest.json"
[ "$full" -eq 0 ] || manifest="$workdir/manifest_full.json"
"$py" "$peers/make_models.py" "${margs[@]}" --workdir "$workdir" --manifest "$manifest" ${make_args[@]+"${make_args[@]}"}
name=results
[ "$full" -eq 0 ] || name=results_full
"$py" "$peers/run_bench.py" --manifest "$manifest" --dvo-bench "$dvo_bench" --out "$workdir/$name" \
  ${bench_args[@]+"${bench_args[@]}"}
echo "run.sh: done in $(( $(date +%s) - start )) s; results in $workdir/$name.md and $name.json"
