#!/usr/bin/env bash
# Trains the bundled model from nothing on this machine's CPU (docs/TRAINING.md, "The bundled
# trained model"): generated sequences -> pose prior (direct alignment) -> self-supervised
# finetuning (preset synthetic-small) -> models/zoo/crocodvo-small-trained.{pth,dvo} and the
# int8 file. About 40 minutes on 2 idle cores.
#
#   bash scripts/make_trained_model.sh [WORK_DIR]      # default out/train
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
work=${1:-out/train}
py=/usr/bin/python3
zoo=models/zoo

for s in 101 102 103 104 105 106; do
  [ -f "$work/seqs/seq$s/rgb.txt" ] ||
    $py scripts/make_sample_stream.py --out "$work/seqs/seq$s" --frames 150 --seed $s --brightness 0.05
done
[ -f "$work/val/seq200/rgb.txt" ] ||
  $py scripts/make_sample_stream.py --out "$work/val/seq200" --frames 90 --seed 200 --brightness 0.05

[ -f "$work/pose_prior.pt" ] ||
  $py scripts/align_pairs.py --data-root "$work/seqs" --out "$work/pose_prior.pt" --jobs 2

$py scripts/train.py --preset synthetic-small --data-root "$work/seqs" --eval-root "$work/val" \
  --pose-prior "$work/pose_prior.pt" --out "$work/run" --threads 2 --resume auto

# The shipped checkpoint: weights and config only (no optimizer state), for the parity tests.
$py - "$work/run/checkpoint.pth" "$zoo/crocodvo-small-trained.pth" <<'PY'
import sys, torch
ck = torch.load(sys.argv[1], map_location="cpu")
torch.save({"model": ck["model"], "dvo_config": ck["dvo_config"], "step": ck["step"],
            "train_config": ck["train_config"]}, sys.argv[2])
PY
$py converter/dvo_convert.py "$zoo/crocodvo-small-trained.pth" -o "$zoo/crocodvo-small-trained.dvo"
# int8: the recipe with --auto-precision on the sample frames (the pose reads the difference of the
# two frames' encoder tokens, so the plain recipe misses the translation budget; docs/QUANTIZATION.md).
$py converter/dvo_convert.py "$zoo/crocodvo-small-trained.pth" -o "$zoo/crocodvo-small-trained-int8.dvo" \
  --precision int8 --auto-precision --calibrate data/sample_stream/rgb
ls -l "$zoo"
