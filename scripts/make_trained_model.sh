#!/usr/bin/env bash
# Trains the bundled model from nothing on this machine's CPU (docs/TRAINING.md, "The bundled
# model's recipe"). Three stages, each a chain of alignments and trainings:
#   1. eighteen generated rooms -> a pose prior by direct alignment (constant depth, then
#      free-depth pairs 8 frames apart), corrected with a trained model's depth
#      (expectation-maximisation rounds) -> an eighteen-room model (self-supervised finetuning,
#      preset synthetic-small with the online E-step);
#   2. that model's depth aligns rooms 101-118 again and eighteen new rooms (125-142) ->
#      the forward-camera correction of the thirty-six rooms' prior (the bas-relief ambiguity)
#      -> the preset without the online E-step on all thirty-six rooms;
#   3. that model's depth aligns the thirty-six rooms again and eighteen new ones (143-160) ->
#      the same training on all 54 rooms -> the bundled model,
#      models/zoo/crocodvo-small-trained.{pth,dvo} and the int8 file.
# About eight and a half hours on 2 idle cores.
#
#   bash scripts/make_trained_model.sh [WORK_DIR]      # default out/train; every step resumes
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
work=${1:-out/train}
py=/usr/bin/python3
zoo=models/zoo
six=$work/seqs        # rooms 101-106: the first depth model's
all=$work/seqs12      # rooms 101-112: the first prior's and the twelve-room model's

gen() {  # gen DIR SEED FRAMES
  [ -f "$1/rgb.txt" ] || $py scripts/make_sample_stream.py --out "$1" --frames "$3" --seed "$2" --brightness 0.05
}
for s in 101 102 103 104 105 106; do
  gen "$six/seq$s" $s 150
  mkdir -p "$all"; [ -e "$all/seq$s" ] || ln -s "../seqs/seq$s" "$all/seq$s"
done
for s in 107 108 109 110 111 112; do gen "$all/seq$s" $s 150; done
gen "$work/val/seq200" 200 90

# The recipe's fixed parts (docs/TRAINING.md): the online E-step from step 250, the pose
# regression kept out of the encoder, 2000 steps.
online=(--set pose_refine_start=250 --set pose_grad_to_encoder=false --max-steps 2000)
train() {  # train DATA_ROOT PRIOR OUT THREADS [ARGS...]
  local data=$1 prior=$2 out=$3 threads=$4; shift 4
  [ -f "$out/done" ] && return
  $py scripts/train.py --preset synthetic-small --data-root "$data" --eval-root "$work/val" \
    --pose-prior "$prior" --out "$out" --threads "$threads" --resume auto "$@"
  touch "$out/done"
}
align() {  # align OUT ARGS...: a prior for the twelve rooms
  local out=$1; shift
  [ -f "$out" ] || $py scripts/align_pairs.py --data-root "$all" --out "$out" --jobs 2 "$@"
}

align "$work/prior12_const.pt"                                          # consecutive pairs, 3 m
align "$work/prior12_long8.pt" --steps-from "$work/prior12_const.pt" --long-stride 8   # free depth
train "$six" "$work/prior12_long8.pt" "$work/run12_depth6" 1 --max-steps 1000         # a first depth
align "$work/prior12_em1.pt" --steps-from "$work/prior12_long8.pt" --long-stride 8 \
  --depth-from "$work/run12_depth6/checkpoint.pth" --depth-cell 0                     # EM round 1
train "$all" "$work/prior12_em1.pt" "$work/run12_em1" 2 "${online[@]}"
align "$work/prior12_em2.pt" --steps-from "$work/prior12_em1.pt" --long-stride 8 \
  --depth-from "$work/run12_em1/checkpoint.pth" --depth-cell 0                        # EM round 2
train "$all" "$work/prior12_em2.pt" "$work/run12" 1 "${online[@]}"                      # 12 rooms

# More rooms: the measured lever on new rooms (docs/TRAINING.md). The new rooms keep the poses
# of their own alignment (a room's poses do not depend on the rooms aligned beside it), their
# long pairs aligned with a trained model's depth (here the twelve-room model's), joined to the
# earlier rooms' prior.
add_rooms() {  # add_rooms FROM_SEQS TO_SEQS PRIOR_IN PRIOR_OUT DEPTH_CHECKPOINT SEED...
  local from=$1 to=$2 prior_in=$3 prior_out=$4 depth=$5; shift 5
  local base=${prior_out%.pt} names=()
  mkdir -p "$to"
  for s in $(ls "$from"); do [ -e "$to/$s" ] || ln -s "../$(basename "$from")/$s" "$to/$s"; done
  for s in "$@"; do gen "$to/seq$s" "$s" 150; names+=("seq$s"); done
  local one=(--data-root "$to" --sequences "${names[@]}" --jobs 2)
  [ -f "${base}_const.pt" ] || $py scripts/align_pairs.py "${one[@]}" --out "${base}_const.pt"
  [ -f "${base}_long8.pt" ] || $py scripts/align_pairs.py "${one[@]}" --out "${base}_long8.pt" \
    --steps-from "${base}_const.pt" --long-stride 8
  [ -f "${base}_em.pt" ] || $py scripts/align_pairs.py "${one[@]}" --out "${base}_em.pt" \
    --steps-from "${base}_long8.pt" --long-stride 8 --depth-from "$depth" --depth-cell 0
  [ -f "$prior_out" ] || $py scripts/merge_priors.py "$prior_in" "${base}_em.pt" --out "$prior_out"
}
add_rooms "$all" "$work/seqs18" "$work/prior12_em2.pt" "$work/prior18.pt" \
  "$work/run12/checkpoint.pth" 113 114 115 116 117 118
train "$work/seqs18" "$work/prior18.pt" "$work/run18" 2 "${online[@]}"            # stage 1's model

# Stage 2. Rooms 101-118 aligned again, their EM round with the eighteen-room model's depth
# (docs/TRAINING.md, "What we tried": the third EM round), and eighteen new rooms aligned the same
# way, joined to it.
r18="$work/run18/checkpoint.pth"
a18=(--data-root "$work/seqs18" --jobs 2)
[ -f "$work/prior18r_const.pt" ] || $py scripts/align_pairs.py "${a18[@]}" --out "$work/prior18r_const.pt"
[ -f "$work/prior18r_long8.pt" ] || $py scripts/align_pairs.py "${a18[@]}" --out "$work/prior18r_long8.pt" \
  --steps-from "$work/prior18r_const.pt" --long-stride 8
[ -f "$work/prior18r_em.pt" ] || $py scripts/align_pairs.py "${a18[@]}" --out "$work/prior18r_em.pt" \
  --steps-from "$work/prior18r_long8.pt" --long-stride 8 --depth-from "$r18" --depth-cell 0
add_rooms "$work/seqs18" "$work/seqs36" "$work/prior18r_em.pt" "$work/prior36.pt" "$r18" \
  125 126 127 128 129 130 131 132 133 134 135 136 137 138 139 140 141 142
# The camera looks where it goes on average: each room's mean sideways angle of the steps is the
# bas-relief ambiguity's trade of yaw against a depth slope, removed ("The bas-relief ambiguity").
[ -f "$work/prior36_fc.pt" ] || $py scripts/merge_priors.py "$work/prior36.pt" --forward-camera \
  --out "$work/prior36_fc.pt"
# No online E-step here: it refines the poses on the network's depth, which misses the slope, so
# it can bring the sideways bias back (measured 0.800x with it, 0.783x without on seq240-259,
# within the recipe's seed spread there; docs/TRAINING.md).
train "$work/seqs36" "$work/prior36_fc.pt" "$work/run36" 1 --set pose_grad_to_encoder=false \
  --max-steps 2000                                                        # stage 2's model (D36n)

# Stage 3. The thirty-six rooms' long pairs aligned again with stage 2's depth (their constant-depth
# and long-pair stages are stage 2's: they do not use a model, and a room's poses do not depend on
# the rooms aligned beside it), eighteen new rooms (143-160) aligned the same way, the forward-camera
# correction, and the same training on all 54 rooms, seed 1 (of the two seeds trained, the one the
# selection rooms picked; docs/TRAINING.md, "Results"). data/priors/ holds this stage's
# prior, room by room.
r36="$work/run36/checkpoint.pth"
[ -f "$work/prior36_long8_all.pt" ] || $py scripts/merge_priors.py "$work/prior18r_long8.pt" \
  "$work/prior36_long8.pt" --out "$work/prior36_long8_all.pt"
[ -f "$work/prior36r_em.pt" ] || $py scripts/align_pairs.py --data-root "$work/seqs36" --jobs 2 \
  --out "$work/prior36r_em.pt" --steps-from "$work/prior36_long8_all.pt" --long-stride 8 \
  --depth-from "$r36" --depth-cell 0
add_rooms "$work/seqs36" "$work/seqs54" "$work/prior36r_em.pt" "$work/prior54.pt" "$r36" \
  143 144 145 146 147 148 149 150 151 152 153 154 155 156 157 158 159 160
[ -f "$work/prior54_fc.pt" ] || $py scripts/merge_priors.py "$work/prior54.pt" --forward-camera \
  --out "$work/prior54_fc.pt"
train "$work/seqs54" "$work/prior54_fc.pt" "$work/run54" 1 --set pose_grad_to_encoder=false \
  --max-steps 2000 --seed 1                                                            # the model

# The shipped checkpoint: weights and config only (no optimizer state), for the parity tests.
$py - "$work/run54/checkpoint.pth" "$zoo/crocodvo-small-trained.pth" <<'PY'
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
