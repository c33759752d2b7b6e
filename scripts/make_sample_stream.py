#!/usr/bin/env python3
"""Render the deterministic synthetic RGB-D sample stream (TUM RGB-D layout).

    python3 scripts/make_sample_stream.py                       # data/sample_stream
    python3 scripts/make_sample_stream.py --out /tmp/dyn --moving-object --frames 60

Relative --out paths are taken relative to the current directory.  Before writing, old
rgb/*.png and depth/*.png in the output folder are removed so that a shorter run leaves
no stale frames behind.  See models/crocodvo/synthetic.py for the conventions.
"""
from __future__ import annotations

import argparse
import glob
import os
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "models"))

from crocodvo import synthetic  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="data/sample_stream", help="output folder")
    ap.add_argument("--frames", type=int, default=24, help="number of frames")
    ap.add_argument("--fps", type=float, default=synthetic.FPS,
                    help="frame rate: the camera path is fixed in time, so a higher rate means less motion per frame")
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=128)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--fov", type=float, default=70.0, help="horizontal field of view [deg]")
    ap.add_argument("--moving-object", action="store_true", help="add one moving box")
    ap.add_argument("--brightness", type=float, default=0.0,
                    help="relative amplitude of a global brightness oscillation (0 = off)")
    ap.add_argument("--supersample", type=int, default=2,
                    help="s x s colour rays per pixel (anti-aliasing)")
    args = ap.parse_args(argv)
    if args.frames < 1 or args.width < 1 or args.height < 1:
        ap.error("--frames, --width and --height must be positive")

    for sub in ("rgb", "depth"):
        for f in glob.glob(os.path.join(args.out, sub, "*.png")):
            os.remove(f)
    t0 = time.time()
    info = synthetic.generate_sequence(
        args.out, args.frames, args.width, args.height, args.seed, fov_deg=args.fov,
        moving_object=args.moving_object, brightness_change=args.brightness,
        supersample=args.supersample, fps=args.fps)
    fx, fy, cx, cy = info["intrinsics"]
    total = 0
    for root, _, files in os.walk(args.out):
        total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
    print(f"wrote {args.frames} frames {args.width}x{args.height} (seed {args.seed}, "
          f"fx={fx:.3f} fy={fy:.3f} cx={cx:.1f} cy={cy:.1f}) to {args.out}: "
          f"{total / 1024:.0f} KiB in {time.time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    from crocodvo.errors import run_cli
    sys.exit(run_cli("make_sample_stream", main))
