#!/usr/bin/env bash
# deploy.dump_outputs (native builds): tools/dvo_dump_outputs on the first 4 frames of
# data/sample_stream with the bundled fp32 model, on the family AUTO picks (2 threads) and on the
# reference family (1 thread); tools/dvo_outputs.py compare must find them within the fp32 parity
# budget, and must refuse a truncated stream. scripts/ci_arm.sh runs the same two programs to
# compare the aarch64 build with this one (docs/DEPLOYMENT.md).
set -euo pipefail
dump=$1 root=$2 out=$3
py=/usr/bin/python3
rm -rf "$out"
mkdir -p "$out"
model=$root/models/zoo/crocodvo-small-dpt-ad.dvo
$py "$root/tools/dvo_outputs.py" frames "$root/data/sample_stream" -n 4 -o "$out/frames.bin"
"$dump" "$model" "$out/frames.bin" "$out/auto.bin" --threads 2
"$dump" "$model" "$out/frames.bin" "$out/reference.bin" --threads 1 --kernels reference
"$dump" "$model" "$out/frames.bin" "$out/short.bin" --frames 3
grep -q "kernels reference" <("$dump" "$model" "$out/frames.bin" "$out/r2.bin" --kernels reference)
$py "$root/tools/dvo_outputs.py" compare --precision fp32 --label "auto vs reference" "$out/reference.bin" "$out/auto.bin"
rc=0
$py "$root/tools/dvo_outputs.py" compare --precision fp32 "$out/auto.bin" "$out/short.bin" > "$out/short.log" || rc=$?
[ "$rc" = 1 ] || { cat "$out/short.log"; echo "a 3-frame stream against a 4-frame one: exit $rc, expected 1"; exit 1; }
echo "deploy.dump_outputs: PASS"
