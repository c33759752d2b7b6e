#!/usr/bin/env -S /usr/bin/python3
"""Regenerates the golden parity set (deterministic): frames, one .dvo per case, expected outputs.

    /usr/bin/python3 tests/golden/make_golden.py [--out tests/golden]

* frames/frame_00{0,1,2}.rgb: 3 consecutive frames (30 Hz) of the synthetic room
  (crocodvo/synthetic.py, scene seed SCENE_SEED) at 112x80, raw RGB uint8, rows packed.
* <case>/model.dvo: crocodvo-tiny, one of 5 variants x {cosine, RoPE100}, weights from
  randomize_for_tests(model, seed), saved as a training checkpoint and converted with
  converter/dvo_convert.py.
* <case>/expected.bin: float32 little-endian; for frames 0, 1, 2: depth (H*W, row-major),
  pose6 (6), pose (16, 4x4 row-major), from crocodvo.stream.run_stream (frame 0: decoded
  against itself, identity pose) on the model evaluated in float64 (the file's float32 weights
  and the float32 preprocessed frames, widened), rounded to float32 once at the end. Why float64:
  float32 PyTorch sums in a CPU-dependent order, and the pose head's small outputs come from
  cancelling sums, so two machines' float32 poses differ by up to 2e-6 relative. The float64
  outputs differ by orders of magnitude less than a float32 ulp, so the file is the same on every
  machine, and it is the exact answer the fp32 runtime and the float32 reference approximate.
* manifest.json: sizes, frame files, cases.

Used by tests/python/test_golden.py (regenerates into a temporary folder and compares) and by
the C++ parity test (tests/cpp/test_parity.cc).
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
for _p in (os.path.join(ROOT, "models"), os.path.join(ROOT, "converter")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import numpy as np  # noqa: E402
import torch  # noqa: E402

CONFIG = "crocodvo-tiny"
WIDTH, HEIGHT = 112, 80
NUM_FRAMES = 3
SCENE_SEED = 11
VARIANTS = ("dvo", "dvo+ad", "dvo+dpt", "dvo+dpt+ad", "dvo-dpt(e)")
POS_EMBEDS = (("cosine", "cosine"), ("RoPE100", "rope"))
BASE_SEED = 1000


def case_name(variant: str, pos_tag: str) -> str:
    """Filesystem-safe: "dvo+dpt+ad", rope -> "dvo_dpt_ad-rope"; "dvo-dpt(e)" -> "dvo-dpt_e-..."."""
    return variant.replace("+", "_").replace("(e)", "_e") + "-" + pos_tag


def cases():
    """(name, variant, pos_embed, seed), in manifest order."""
    out = []
    for i, v in enumerate(VARIANTS):
        for j, (pe, tag) in enumerate(POS_EMBEDS):
            out.append((case_name(v, tag), v, pe, BASE_SEED + 10 * i + j))
    return out


def render_frames():
    from crocodvo import synthetic
    scene = synthetic.make_scene(SCENE_SEED)
    intr = synthetic.intrinsics_from_fov(WIDTH, HEIGHT)
    frames = []
    for t in synthetic.timestamps(NUM_FRAMES):
        pose = synthetic.camera_pose(scene, float(t))
        rgb, _ = synthetic.render_frame(scene, pose, intr, WIDTH, HEIGHT, time=float(t))
        frames.append(np.ascontiguousarray(rgb, dtype=np.uint8))
    return frames


def expected_record(outputs) -> np.ndarray:
    parts = []
    for o in outputs:
        parts += [o.depth[0, 0].reshape(-1), o.pose6[0].reshape(-1), o.pose[0].reshape(-1)]
    return torch.cat([p.detach().to(torch.float32) for p in parts]).numpy().astype("<f4")


def make_golden(out_dir: str, quiet: bool = False) -> dict:
    from crocodvo.checkpoint import save_training_checkpoint
    from crocodvo.config import get_config
    from crocodvo.model import CroCoDVO, randomize_for_tests
    from crocodvo.stream import run_stream
    from dvo_convert import convert

    torch.manual_seed(0)
    torch.set_num_threads(2)
    os.makedirs(os.path.join(out_dir, "frames"), exist_ok=True)
    frames = render_frames()
    frame_files = []
    for i, f in enumerate(frames):
        rel = f"frames/frame_{i:03d}.rgb"
        with open(os.path.join(out_dir, rel), "wb") as fh:
            fh.write(f.tobytes())
        frame_files.append(rel)

    manifest = {"width": WIDTH, "height": HEIGHT, "frames": frame_files, "cases": [],
                "config": CONFIG, "scene_seed": SCENE_SEED,
                "expected_layout": "float32 LE; per frame in order: depth[height*width] row-major, "
                                   "pose6[6] (axis-angle rad | translation), pose[16] 4x4 row-major T_prev_cur"}
    with tempfile.TemporaryDirectory(prefix="dvo_golden_") as tmp:
        for name, variant, pos_embed, seed in cases():
            cfg = get_config(CONFIG, variant, pos_embed=pos_embed)
            assert (cfg.img_width, cfg.img_height) == (WIDTH, HEIGHT)
            torch.manual_seed(seed)
            model = randomize_for_tests(CroCoDVO(cfg), seed).eval()
            ckpt = os.path.join(tmp, "model.pth")   # same basename every case: the description is stable
            save_training_checkpoint(ckpt, model, cfg)
            os.makedirs(os.path.join(out_dir, name), exist_ok=True)
            convert(ckpt, os.path.join(out_dir, name, "model.dvo"), quiet=True)
            rec = expected_record(run_stream(copy.deepcopy(model).double(), frames, cfg))
            assert rec.size == NUM_FRAMES * (WIDTH * HEIGHT + 6 + 16)
            with open(os.path.join(out_dir, name, "expected.bin"), "wb") as fh:
                fh.write(rec.tobytes())
            manifest["cases"].append({"name": name, "variant": variant, "pos_embed": pos_embed, "seed": seed,
                                      "model": f"{name}/model.dvo", "expected": f"{name}/expected.bin",
                                      "depth_floats": WIDTH * HEIGHT})
            if not quiet:
                print(f"make_golden: {name}: {variant}, {pos_embed}, seed {seed}")
    with open(os.path.join(out_dir, "manifest.json"), "w") as fh:
        json.dump(manifest, fh, indent=1)
        fh.write("\n")
    return manifest


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Regenerate the golden parity set.")
    p.add_argument("--out", default=HERE, help="output folder (default: tests/golden)")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    m = make_golden(args.out, quiet=args.quiet)
    if not args.quiet:
        print(f"make_golden: wrote {len(m['cases'])} cases and {len(m['frames'])} frames to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
