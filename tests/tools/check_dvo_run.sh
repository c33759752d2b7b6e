#!/usr/bin/env bash
# dvo_run on the first 6 frames of data/sample_stream; checks depth PNGs, previews, trajectory.
set -euo pipefail
dvo_run=$1 root=$2 out=$3
rm -rf "$out"
"$dvo_run" --model "$root/models/zoo/crocodvo-small-dpt-ad.dvo" --input "$root/data/sample_stream" \
  --out "$out" --threads 2 --max-frames 6 --quiet
for i in 000000 000005; do
  for d in depth preview; do
    f="$out/$d/$i.png"
    [ -s "$f" ] || { echo "missing $f"; exit 1; }
    [ "$(head -c 8 "$f" | od -An -tx1 | tr -d ' \n')" = "89504e470d0a1a0a" ] || { echo "$f is not a PNG"; exit 1; }
  done
done
[ ! -e "$out/depth/000006.png" ] || { echo "--max-frames 6 wrote a 7th frame"; exit 1; }
lines=$(grep -vc '^#' "$out/trajectory.txt")
[ "$lines" -eq 6 ] || { echo "trajectory has $lines poses, expected 6"; exit 1; }
first=$(grep -v '^#' "$out/trajectory.txt" | head -1)
[ "$first" = "0.000000 0.000000000 0.000000000 0.000000000 0.000000000 0.000000000 0.000000000 1.000000000" ] || {
  echo "first pose is not the identity: $first"; exit 1; }
# Timestamps come from rgb.txt (30 Hz); quaternions are unit norm.
awk '!/^#/ { n = sqrt($5*$5 + $6*$6 + $7*$7 + $8*$8); if (n < 0.999999 || n > 1.000001) { print "bad quaternion: " $0; exit 1 } }' \
  "$out/trajectory.txt"
[ "$(grep -v '^#' "$out/trajectory.txt" | sed -n 2p | cut -d' ' -f1)" = "0.033333" ] || { echo "timestamps not from rgb.txt"; exit 1; }
echo "dvo_run output checked: 6 frames"
