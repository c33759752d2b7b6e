#!/usr/bin/env bash
# The main job: installs what is needed, builds, and streams the bundled sample sequence through
# the bundled model, writing depth PNGs, colour previews, the TUM trajectory and a coloured point
# cloud (every 4th frame, binary PLY) to out/demo/.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh
bash scripts/build.sh
model=models/zoo/crocodvo-small-trained.dvo
out=${DVO_DEMO_OUT:-out/demo}
./build/tools/dvo_run --model "$model" --input data/sample_stream --out "$out" --threads 2 --pose-refine \
  --cloud "$out/cloud.ply" --cloud-every 4
echo "demo: open $out/preview/*.png for the depth previews; $out/trajectory.txt is the trajectory;"
echo "demo: $out/cloud.ply opens in MeshLab, CloudCompare or Open3D"
