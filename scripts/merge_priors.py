#!/usr/bin/env -S /usr/bin/python3
"""Join pose priors of disjoint sequences into one (crocodvo.align.merge_priors):

    scripts/merge_priors.py OLD_ROOMS.pt NEW_ROOMS.pt --out ALL_ROOMS.pt

Rooms added to a training set later keep the poses their own alignment gave them; only the
consecutive poses are kept (what the trainer reads). The priors must share the constant depth.
--forward-camera then removes each room's mean sideways translation direction
(crocodvo.align.forward_camera_prior: for a camera that on average looks where it goes; one
prior may be given alone for that).
"""
from __future__ import annotations

import argparse
import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "models"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("priors", nargs="+", help="pose priors (align_pairs.py outputs), in order")
    p.add_argument("--out", required=True)
    p.add_argument("--forward-camera", action="store_true",
                   help="remove each sequence's mean sideways translation direction (the bas-relief bias)")
    a = p.parse_args(argv)
    import torch
    from crocodvo.align import forward_camera_prior, load_prior, merge_priors
    from crocodvo.safe_load import UnsafeCheckpointError
    try:
        merged = merge_priors([load_prior(path) for path in a.priors])  # restricted unpickling
        if a.forward_camera:
            merged = forward_camera_prior(merged)
    except (UnsafeCheckpointError, ValueError, OSError) as e:
        from crocodvo.errors import report
        return report("merge_priors", e)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    torch.save(merged, a.out)
    names = sorted({str(k[0]) for k in merged["keys"]})
    print(f"{len(merged['keys'])} consecutive poses of {len(names)} sequences -> {a.out}")
    return 0


if __name__ == "__main__":
    from crocodvo.errors import run_cli
    sys.exit(run_cli("merge_priors", main))
