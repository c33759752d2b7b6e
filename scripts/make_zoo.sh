#!/usr/bin/env bash
# Regenerates the bundled demo model: crocodvo-small, CroCo-DVO+DPT+Ad, cosine positions, with
# deterministic random weights (seed 1), converted to fp32 .dvo. Same script, same bytes
# (tests/python/test_zoo.py checks it). Replaced by a trained model once training lands.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
/usr/bin/python3 "$root/scripts/make_random_checkpoint.py" --config crocodvo-small --variant dvo+dpt+ad \
  --seed 1 -o "$tmp/crocodvo-small-dpt-ad.pth" --dvo "${1:-$root/models/zoo/crocodvo-small-dpt-ad.dvo}"
