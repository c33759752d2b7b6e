#!/usr/bin/python3
"""The raw frames and outputs of tools/dvo_dump_outputs, and the comparison of two outputs files
within the documented per-precision budgets (docs/DEPLOYMENT.md, "Same results on both
architectures"). numpy only: runs wherever the outputs are, with Debian's /usr/bin/python3.

  dvo_outputs.py frames [SAMPLE_DIR] -o FRAMES.bin [-n 8]
      the first N frames of a TUM-layout folder (rgb.txt order; default data/sample_stream) as one
      raw file for dvo_dump_outputs (format in tools/dvo_dump_outputs.cc)
  dvo_outputs.py compare --precision fp32|fp16|int8 REF.bin OUT.bin [--label L]
      every frame of OUT against REF (the reference, e.g. the x86-64 run), worst values printed,
      exit 1 when any frame or frame pair is outside the precision's budget, 2 on bad files

Budgets (each per frame for depth, per frame pair (t-1, t) for the pose):
  fp32  depth relative L2 <= 1e-4, pose6 and 4x4 pose relative L2 <= 1e-4: the foundation's
        parity budget (tests/cpp/test_parity.cc kParityBudget, docs/DEPLOYMENT.md)
  fp16  depth AbsRel <= 1e-3, pose6 relative L2 <= 1e-3 (docs/QUANTIZATION.md "Accuracy budget")
  int8  depth AbsRel <= 0.01, rotation difference <= 0.05 deg, translation direction difference
        <= 1 deg (docs/QUANTIZATION.md "Accuracy budget")
The metrics are those of tests/python/test_quantize.py (differences, rotation_angle_deg,
vector_angle_deg), mirrored here so that this file needs numpy alone;
tests/python/test_dvo_outputs.py checks that the two agree.
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
import struct
import sys
from typing import Dict, List, NamedTuple

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FRAMES_MAGIC = b"DVOFRM1\0"
OUT_MAGIC = b"DVOOUT1\0"
OUT_HEADER = 128

# (metric, budget) per precision; the metric names are the keys of differences().
PARITY_BUDGET = 1e-4           # tests/cpp/test_parity.cc kParityBudget
BUDGETS: Dict[str, List[tuple]] = {
    "fp32": [("depth_rel_l2", PARITY_BUDGET), ("pose6_rel_l2", PARITY_BUDGET), ("pose_rel_l2", PARITY_BUDGET)],
    "fp16": [("absrel", 1e-3), ("pose6_rel_l2", 1e-3)],                      # test_quantize FP16_*
    "int8": [("absrel", 0.01), ("rotation_deg", 0.05), ("translation_dir_deg", 1.0)],  # INT8_*
}


# ---- files -------------------------------------------------------------------------------------

def _read_png(path: str) -> np.ndarray:
    # models/crocodvo/pngio.py by file: importing the package would import torch.
    spec = importlib.util.spec_from_file_location("pngio", os.path.join(ROOT, "models", "crocodvo", "pngio.py"))
    pngio = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pngio)
    return np.asarray(pngio.read_png(path))


def write_frames(sample_dir: str, out: str, count: int) -> List[str]:
    rows = [l.split() for l in open(os.path.join(sample_dir, "rgb.txt")) if l.strip() and not l.startswith("#")]
    names = [name for _, name in rows][:count]
    if len(names) < count:
        raise SystemExit(f"dvo_outputs: {sample_dir} has {len(names)} frames, {count} asked")
    imgs = []
    for name in names:
        img = _read_png(os.path.join(sample_dir, name))
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] < 3:
            raise SystemExit(f"dvo_outputs: {name}: not an 8-bit RGB image ({img.shape}, {img.dtype})")
        imgs.append(np.ascontiguousarray(img[:, :, :3]))
    h, w = imgs[0].shape[:2]
    if any(i.shape[:2] != (h, w) for i in imgs):
        raise SystemExit("dvo_outputs: frames of different sizes")
    with open(out, "wb") as f:
        f.write(FRAMES_MAGIC + struct.pack("<4I", w, h, len(imgs), 0))
        for i in imgs:
            f.write(i.tobytes())
    return names


class Frame(NamedTuple):
    depth: np.ndarray   # float32 [h][w]
    pose: np.ndarray    # float64 [4][4] (stored float32), T_prev_cur
    pose6: np.ndarray   # float64 [6]
    frame_index: int
    is_first_frame: bool


class Outputs(NamedTuple):
    path: str
    kernels: str
    model: str
    arch: str
    threads: int
    frames: List[Frame]


def _cstr(b: bytes) -> str:
    return b.split(b"\0", 1)[0].decode("ascii", "replace")


def read_outputs(path: str) -> Outputs:
    data = open(path, "rb").read()
    if len(data) < OUT_HEADER or data[:8] != OUT_MAGIC:
        raise ValueError(f"{path}: not a dvo_dump_outputs file (magic DVOOUT1)")
    count, w, h, threads = struct.unpack_from("<4I", data, 8)
    kernels, model, arch = _cstr(data[24:40]), _cstr(data[40:104]), _cstr(data[104:120])
    rec = (16 + 6 + 2 + w * h) * 4
    if len(data) != OUT_HEADER + count * rec:
        raise ValueError(f"{path}: {len(data)} bytes, {OUT_HEADER + count * rec} expected for {count} frames of {w}x{h}")
    frames = []
    for t in range(count):
        o = OUT_HEADER + t * rec
        pose = np.frombuffer(data, "<f4", 16, o).astype(np.float64).reshape(4, 4)
        pose6 = np.frombuffer(data, "<f4", 6, o + 64).astype(np.float64)
        idx, first = struct.unpack_from("<2I", data, o + 88)
        depth = np.frombuffer(data, "<f4", w * h, o + 96).reshape(h, w).copy()
        frames.append(Frame(depth, pose, pose6, idx, bool(first)))
    return Outputs(path, kernels, model, arch, threads, frames)


# ---- metrics (tests/python/test_quantize.py uses these two angle functions) ----------------------

def rotation_angle_deg(R: np.ndarray) -> float:
    # atan2 of (sin, cos) of the angle: acos of the trace alone loses small angles to rounding.
    s = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    return math.degrees(math.atan2(s, c))


def vector_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b))))


def _rel_l2(a: np.ndarray, b: np.ndarray) -> float:
    # tests/cpp/test_util.cc rel_l2 (the parity tests' metric).
    return float(np.linalg.norm(a - b) / max(float(np.linalg.norm(b)), 1e-30))


def differences(q, ref) -> Dict[str, np.ndarray]:
    """Per frame (depth) and per frame pair (pose, frames 1..) differences of stream q against ref:
    test_quantize.differences, plus the 4x4 pose's relative L2 of the parity tests."""
    d = {"absrel": [], "depth_rel_l2": [], "rotation_deg": [], "translation_dir_deg": [], "pose6_rel_l2": [],
         "pose_rel_l2": []}
    for t, (a, b) in enumerate(zip(q, ref)):
        da, db = a.depth.astype(np.float64), b.depth.astype(np.float64)
        d["absrel"].append(float(np.mean(np.abs(da - db) / db)))
        d["depth_rel_l2"].append(float(np.linalg.norm(da - db) / np.linalg.norm(db)))
        if t == 0:
            continue
        d["rotation_deg"].append(rotation_angle_deg(a.pose[:3, :3].T @ b.pose[:3, :3]))
        d["translation_dir_deg"].append(vector_angle_deg(a.pose[:3, 3], b.pose[:3, 3]))
        d["pose6_rel_l2"].append(float(np.linalg.norm(a.pose6 - b.pose6) / np.linalg.norm(b.pose6)))
        d["pose_rel_l2"].append(_rel_l2(a.pose, b.pose))
    return {k: np.asarray(v) for k, v in d.items()}


# ---- compare -----------------------------------------------------------------------------------

def compare(ref: Outputs, out: Outputs, precision: str, label: str) -> List[str]:
    """Prints the worst values; returns the breaches (empty: within budget)."""
    problems = []
    if len(ref.frames) != len(out.frames) or len(ref.frames) < 2:
        return [f"{len(out.frames)} frames against {len(ref.frames)} (at least 2, the same number, needed)"]
    if ref.frames[0].depth.shape != out.frames[0].depth.shape:
        return [f"depth {out.frames[0].depth.shape} against {ref.frames[0].depth.shape}"]
    for t, (a, b) in enumerate(zip(out.frames, ref.frames)):
        if a.frame_index != t or b.frame_index != t or a.is_first_frame != (t == 0) or b.is_first_frame != (t == 0):
            problems.append(f"frame {t}: frame_index / is_first_frame {a.frame_index}/{a.is_first_frame} "
                            f"against {b.frame_index}/{b.is_first_frame}")
        if not np.all(np.isfinite(a.depth)) or not np.all(np.isfinite(a.pose6)):
            problems.append(f"frame {t}: not finite")
    for f in (out.frames[0], ref.frames[0]):   # the first frame's pose is the identity by contract
        if not (np.array_equal(f.pose, np.eye(4)) and not f.pose6.any()):
            problems.append("frame 0: pose is not the identity")
    d = differences(out.frames, ref.frames)
    worst = ", ".join(f"{k} {d[k].max():.3g}" for k in
                      ("depth_rel_l2", "absrel", "pose6_rel_l2", "pose_rel_l2", "rotation_deg", "translation_dir_deg"))
    print(f"dvo_outputs: {label}: {precision}, {out.arch} {out.kernels} vs {ref.arch} {ref.kernels}, "
          f"{len(out.frames)} frames: worst {worst}")
    for metric, budget in BUDGETS[precision]:
        bad = np.flatnonzero(d[metric] > budget)
        first = 0 if metric in ("absrel", "depth_rel_l2") else 1   # pose metrics start at pair (0, 1)
        if bad.size:
            problems.append(f"{metric} over {budget:g} at {'frames' if first == 0 else 'pairs ending at'} "
                            f"{(bad + first).tolist()}: {d[metric][bad].tolist()}")
    budgets = ", ".join(f"{m} <= {b:g}" for m, b in BUDGETS[precision])
    print(f"dvo_outputs: {label}: {precision} budget {budgets}: {'FAIL' if problems else 'pass'}")
    for p in problems:
        print(f"dvo_outputs: {label}: FAIL: {p}")
    return problems


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("frames", help="write a raw frames file for dvo_dump_outputs")
    f.add_argument("sample_dir", nargs="?", default=os.path.join(ROOT, "data", "sample_stream"))
    f.add_argument("-o", "--output", required=True)
    f.add_argument("-n", "--count", type=int, default=8)
    c = sub.add_parser("compare", help="compare two dvo_dump_outputs files within a precision's budget")
    c.add_argument("--precision", required=True, choices=sorted(BUDGETS))
    c.add_argument("--label", default="")
    c.add_argument("reference")
    c.add_argument("output")
    args = p.parse_args(argv)
    if args.cmd == "frames":
        names = write_frames(args.sample_dir, args.output, args.count)
        print(f"dvo_outputs: {len(names)} frames ({names[0]} .. {names[-1]}) -> {args.output}")
        return 0
    try:
        ref, out = read_outputs(args.reference), read_outputs(args.output)
    except (OSError, ValueError) as e:
        print(f"dvo_outputs: {e}", file=sys.stderr)
        return 2
    label = args.label or f"{os.path.basename(args.output)} vs {os.path.basename(args.reference)}"
    return 1 if compare(ref, out, args.precision, label) else 0


if __name__ == "__main__":
    sys.exit(main())
