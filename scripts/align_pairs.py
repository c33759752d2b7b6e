#!/usr/bin/env -S /usr/bin/python3
"""Pose prior for training: direct photometric alignment of consecutive frames (crocodvo.align).

    scripts/align_pairs.py --dataset synthetic --data-root SEQS --out SEQS/pose_prior.pt
    scripts/train.py --preset synthetic-small ... --pose-prior SEQS/pose_prior.pt

aligns consecutive frames with a constant depth. The second stage

    scripts/align_pairs.py --dataset synthetic --data-root SEQS --steps-from SEQS/pose_prior.pt \
        --long-stride 8 --out SEQS/pose_prior_long8.pt

adds pairs 8 frames apart aligned with a free depth and corrects the consecutive translations
with them (docs/TRAINING.md, "What we tried": the pose prior's translation). With --depth-from CHECKPOINT
--depth-cell 0 the long pairs are aligned with that trained model's depth instead (one
expectation-maximisation round). The bundled recipe runs all three, the last twice
(scripts/make_trained_model.sh); scripts/merge_priors.py joins the priors of rooms added later.
No ground truth is used; where the sequences have some, the prior's errors are printed as a
diagnostic. --ground-truth writes the sequences' ground-truth poses in the prior's layout
instead, a diagnostic of the ceiling a perfect pose sets (docs/TRAINING.md), never a recipe.
--jobs N splits the sequences over N processes (one thread each); a sequence's poses do not
depend on the split.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "models"))


def parse_args(argv=None):
    from crocodvo.data import DATASET_KINDS
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", default="synthetic", choices=DATASET_KINDS)
    p.add_argument("--data-root", required=True)
    p.add_argument("--sequences", nargs="+", help="sequence folder names under --data-root")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"),
                   help="at the frames' resolution; overrides intrinsics.txt (as scripts/train.py's)")
    p.add_argument("--resize-frames", action="store_true",
                   help="accept frames of several sizes in a sequence (as scripts/train.py's)")
    p.add_argument("--out", required=True)
    p.add_argument("--width", type=int, default=80, help="alignment resolution (default 80x64)")
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--depth", type=float, default=3.0, help="the constant depth [m]; sets the translation scale")
    p.add_argument("--iters", type=int, default=60)
    p.add_argument("--long-stride", type=int, default=0,
                   help="also align pairs this many frames apart with free depth and correct the "
                        "consecutive translations with them (0: off; the bundled recipe uses 8)")
    p.add_argument("--long-iters", type=int, default=200)
    p.add_argument("--depth-cell", type=int, default=4, help="free-depth grid cell [px] for the long pairs")
    p.add_argument("--steps-from", help="reuse the consecutive poses of this prior instead of aligning them again")
    p.add_argument("--depth-from", metavar="CHECKPOINT",
                   help="align the long pairs with this trained model's depth instead of the constant "
                        "(one expectation-maximisation round; --depth-cell 0 keeps it as it is)")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--ground-truth", action="store_true",
                   help="diagnostic: write the sequences' ground-truth consecutive poses instead of aligning")
    return p.parse_args(argv)


def _align_some(args):
    a, names = args
    import torch
    torch.set_num_threads(1)
    from crocodvo.align import align_sequences, load_prior
    from crocodvo.data import load_sequences
    seqs = load_sequences(a.dataset, a.data_root, None, a.intrinsics, names, a.resize_frames)
    steps_from = load_prior(a.steps_from) if a.steps_from else None  # restricted unpickling
    depth_model = None
    if a.depth_from:
        from crocodvo.checkpoint import model_from_training_checkpoint
        depth_model = model_from_training_checkpoint(a.depth_from)
    return align_sequences(seqs, a.width, a.height, a.depth, a.iters,
                           log=lambda m: print(f"[{','.join(names)}] {m}", flush=True),
                           long_stride=a.long_stride, long_iters=a.long_iters, depth_cell=a.depth_cell,
                           steps_from=steps_from, depth_model=depth_model)


def main(argv=None) -> int:
    from crocodvo.errors import InputError, report
    a = parse_args(argv)
    if a.depth_from and a.long_stride <= 0:
        return report("align_pairs", InputError("--depth-from aligns the long pairs: it needs --long-stride"))
    import torch
    from crocodvo.align import PosePrior, prior_errors
    from crocodvo.data import load_sequences

    def load(names):
        return load_sequences(a.dataset, a.data_root, None, a.intrinsics, names, a.resize_frames)

    try:
        names = a.sequences or [s.name for s in load(None)]
    except (ValueError, OSError) as e:  # InputError: a bad frame or intrinsics file, named
        return report("align_pairs", e)
    if a.ground_truth:
        if a.steps_from or a.depth_from or a.long_stride:
            return report("align_pairs", InputError(
                "--ground-truth aligns nothing: it takes no --steps-from, --depth-from or --long-stride"))
        from crocodvo.align import ground_truth_prior
        try:
            content = ground_truth_prior(load(names), a.depth)
        except ValueError as e:
            return report("align_pairs", InputError(f"--ground-truth: {e}"))
        os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
        torch.save(content, a.out)
        print(f"{len(content['keys'])} ground-truth consecutive poses of {len(names)} sequences -> {a.out} "
              "(a diagnostic, not a prior made without ground truth)")
        return 0
    jobs = max(1, min(a.jobs, len(names)))
    groups = [names[k::jobs] for k in range(jobs)]
    t0 = time.time()
    from crocodvo.safe_load import UnsafeCheckpointError
    try:
        if jobs == 1:
            parts = [_align_some((a, groups[0]))]
        else:
            import multiprocessing as mp
            with mp.get_context("spawn").Pool(jobs) as pool:
                parts = pool.map(_align_some, [(a, g) for g in groups])
    except (UnsafeCheckpointError, InputError, OSError) as e:  # --steps-from / --depth-from refused, a bad frame
        return report("align_pairs", e)
    content = dict(parts[0])
    content["keys"] = [k for p in parts for k in p["keys"]]
    for key in ("T_prev_cur", "T_prev_cur_direct", "T_long"):
        if key in content:
            content[key] = torch.cat([p[key] for p in parts])
    if "long_keys" in content:
        content["long_keys"] = [k for p in parts for k in p["long_keys"]]
    prior = PosePrior(content)  # validates
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    torch.save(content, a.out)
    print(f"{len(content['keys'])} consecutive poses of {len(names)} sequences -> {a.out} "
          f"({time.time() - t0:.0f} s)")
    # Where the sequences have ground-truth poses (generated data), say how good the prior is.
    errors = prior_errors(prior, load(names))
    if errors:
        print("against ground truth (diagnostic only): " + ", ".join(f"{k} {v:.2f}" for k, v in errors.items()))
    return 0


if __name__ == "__main__":
    from crocodvo.errors import run_cli
    sys.exit(run_cli("align_pairs", main))
