#!/usr/bin/env bash
# Predicted speed on Arm cores (docs/DEPLOYMENT.md, "Arm speed"): instructions counted under
# qemu-aarch64, cycles from llvm-mca's scheduling models. Installs what it needs (llvm-16,
# qemu-user, the cross build through scripts/ci_arm.sh) and runs:
#
#   bash bench/arm/predict.sh MODEL.dvo [predict.py options]     per-stage table of one model file
#   bash bench/arm/predict.sh --peers DIR [predict_peers.py ...] our frame beside ONNX Runtime's
#   bash bench/arm/predict.sh --calibrate MODEL.dvo [...]        the same method on this x86-64
#                                                                 machine, against dvo_bench's times
# A prediction, never a measurement: see bench/arm/predict.py for what the model leaves out.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
need=()
for p in llvm-16 qemu-user gcc; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}" >&2
fi
mode=model
case "${1:-}" in
  --peers) mode=peers; shift ;;
  --calibrate) mode=calibrate; shift ;;
  ""|-h|--help) sed -n '2,10p' "$0"; exit 2 ;;
esac
if [ "$mode" = calibrate ]; then
  [ -x build/bench/dvo_bench ] || bash scripts/build.sh >&2
  exec /usr/bin/python3 bench/arm/predict.py --arch x86_64 --family x86_avx2 --measure "$@"
fi
[ -x build/aarch64/bench/dvo_bench ] || DVO_ARM_BUILD_ONLY=1 bash scripts/ci_arm.sh >&2
if [ "$mode" = peers ]; then
  exec /usr/bin/python3 bench/arm/predict_peers.py "$@"
fi
exec /usr/bin/python3 bench/arm/predict.py "$@"
