#!/usr/bin/env bash
# Installs every Debian 12 package the project needs. Idempotent: packages already present
# are skipped, so a second run costs only the dpkg queries. Needs root (or sudo).
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config
  libflatbuffers-dev flatbuffers-compiler
  libxnnpack-dev libpthreadpool-dev libcpuinfo-dev
  libgtest-dev libgmock-dev libbenchmark-dev nlohmann-json3-dev
  libeigen3-dev libopencv-dev
  clang libclang-rt-14-dev llvm
  python3-torch python3-numpy python3-flatbuffers python3-pytest libopenblas0-pthread
  python3-onnx python3-pil
  visp-images-data  # real camera sequences: the real-camera tests and scripts/eval_real.sh (evaluation only)
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#packages[@]} packages present"
  exit 0
fi

echo "setup: installing ${missing[*]}"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
