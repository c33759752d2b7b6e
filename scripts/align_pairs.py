#!/usr/bin/env -S /usr/bin/python3
"""Pose prior for training: direct photometric alignment of consecutive frames (crocodvo.align).

    scripts/align_pairs.py --dataset synthetic --data-root SEQS --out SEQS/pose_prior.pt
    scripts/train.py --preset synthetic-small ... --pose-prior SEQS/pose_prior.pt

No ground truth is read. --jobs N splits the sequences over N processes (one thread each).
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
    p.add_argument("--out", required=True)
    p.add_argument("--width", type=int, default=80, help="alignment resolution (default 80x64)")
    p.add_argument("--height", type=int, default=64)
    p.add_argument("--depth", type=float, default=3.0, help="the constant depth [m]; sets the translation scale")
    p.add_argument("--iters", type=int, default=60)
    p.add_argument("--jobs", type=int, default=1)
    return p.parse_args(argv)


def _align_some(args):
    a, names = args
    import torch
    torch.set_num_threads(1)
    from crocodvo.align import align_sequences
    from crocodvo.data import load_sequences
    seqs = load_sequences(a.dataset, a.data_root, None, None, names)
    return align_sequences(seqs, a.width, a.height, a.depth, a.iters,
                           log=lambda m: print(f"[{','.join(names)}] {m}", flush=True))


def main(argv=None) -> int:
    a = parse_args(argv)
    import torch
    from crocodvo.align import PosePrior
    from crocodvo.data import load_sequences
    names = a.sequences or [s.name for s in load_sequences(a.dataset, a.data_root, None, None, None)]
    jobs = max(1, min(a.jobs, len(names)))
    groups = [names[k::jobs] for k in range(jobs)]
    t0 = time.time()
    if jobs == 1:
        parts = [_align_some((a, groups[0]))]
    else:
        import multiprocessing as mp
        with mp.get_context("spawn").Pool(jobs) as pool:
            parts = pool.map(_align_some, [(a, g) for g in groups])
    content = dict(parts[0])
    content["keys"] = [k for p in parts for k in p["keys"]]
    content["T_prev_cur"] = torch.cat([p["T_prev_cur"] for p in parts])
    PosePrior(content)  # validates
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    torch.save(content, a.out)
    print(f"{len(content['keys'])} consecutive poses of {len(names)} sequences -> {a.out} "
          f"({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
