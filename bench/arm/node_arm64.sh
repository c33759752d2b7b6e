#!/usr/bin/env bash
# Debian's Node.js for aarch64, unpacked into a tree that qemu-aarch64 runs from, so that
# onnxruntime-node's aarch64 build (bench/peers/node_modules) runs under qemu for
# bench/arm/predict.py. The host's own node is left alone: Debian's nodejs:arm64 cannot be
# installed beside the host's nodejs, so its packages are downloaded and unpacked, and their
# shared-library dependencies installed as :arm64 (Multi-Arch: same).
#
#   bash bench/arm/node_arm64.sh [DIR]      (default build/predict/node-arm64; prints DIR)
#   qemu-aarch64 -L DIR -E LD_LIBRARY_PATH=DIR/usr/lib/aarch64-linux-gnu DIR/usr/bin/node ...
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
dir=${1:-$root/build/predict/node-arm64}
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
if [ -x "$dir/usr/bin/node" ]; then echo "$dir"; exit 0; fi
libs=(libc6:arm64 libstdc++6:arm64 libuv1:arm64 libbrotli1:arm64 libc-ares2:arm64 libicu72:arm64
      libssl3:arm64 zlib1g:arm64 libnghttp2-14:arm64)
dpkg --print-foreign-architectures | grep -qx arm64 || { $SUDO dpkg --add-architecture arm64; $SUDO apt-get update -qq; }
$SUDO apt-get install -y -qq --no-install-recommends "${libs[@]}" >&2
mkdir -p "$dir/debs"
# node:arm64 and libnode108:arm64 carry the binaries; the three arch-independent packages carry
# the JavaScript that Debian's node loads from /usr/share/nodejs at start.
(cd "$dir/debs" && apt-get download nodejs:arm64 libnode108:arm64 node-acorn node-cjs-module-lexer node-undici >&2)
for deb in "$dir"/debs/*.deb; do dpkg-deb -x "$deb" "$dir"; done
qemu-aarch64 -L "$dir" -E LD_LIBRARY_PATH="$dir/usr/lib/aarch64-linux-gnu" "$dir/usr/bin/node" \
  -e 'if (process.arch !== "arm64") process.exit(1)' >&2
echo "$dir"
