#!/usr/bin/python3
"""The README's picture, docs/img/demo.png, from the files the demo writes (scripts/demo.sh):
six frames of data/sample_stream over their depth previews, and a top view (x-z plane of the first
camera) of the demo's trajectory against the ground truth, Sim(3)-aligned (the trajectory is in
the depth's relative units).

    bash scripts/demo.sh && /usr/bin/python3 scripts/make_readme_figure.py [--demo out/demo] [--out docs/img/demo.png]

PIL and NumPy only (no plotting library on the machine).
"""
import argparse
import os
import sys

import numpy as np
from PIL import Image, ImageDraw

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "data", "sample_stream")


def read_tum(path):
    rows = [l.split() for l in open(path) if l.strip() and not l.startswith("#")]
    return np.array([[float(v) for v in r] for r in rows])


def sim3_align(est, gt):
    """s, R, t minimising |s R est + t - gt| (Umeyama), est and gt [N][3]."""
    me, mg = est.mean(0), gt.mean(0)
    e, g = est - me, gt - mg
    U, D, Vt = np.linalg.svd(g.T @ e / len(est))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var = (e ** 2).sum() / len(est)
    s = np.trace(np.diag(D) @ S) / var if var > 0 else 1.0
    return s, R, mg - s * R @ me


def top_view(est_xz, gt_xz, size):
    """A square panel: ground truth in grey, the estimate in orange, x right, z up."""
    img = Image.new("RGB", (size, size), (255, 255, 255))
    d = ImageDraw.Draw(img)
    pts = np.concatenate([est_xz, gt_xz])
    lo, hi = pts.min(0), pts.max(0)
    span = max(hi - lo) * 1.15 or 1.0
    centre = (lo + hi) / 2

    def px(p):
        return (size / 2 + (p[0] - centre[0]) / span * size, size / 2 - (p[1] - centre[1]) / span * size)

    for path, colour, width in ((gt_xz, (150, 150, 150), 4), (est_xz, (230, 120, 20), 2)):
        d.line([px(p) for p in path], fill=colour, width=width)
        x, y = px(path[0])
        d.ellipse([x - 4, y - 4, x + 4, y + 4], outline=colour, width=2)
    d.text((8, 6), "top view: truth grey, dvo orange", fill=(0, 0, 0))
    return img


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demo", default=os.path.join(ROOT, "out", "demo"))
    p.add_argument("--out", default=os.path.join(ROOT, "docs", "img", "demo.png"))
    p.add_argument("--frames", type=int, default=6)
    a = p.parse_args(argv)
    names = [l.split()[1] for l in open(os.path.join(SAMPLE, "rgb.txt")) if l.strip() and not l.startswith("#")]
    picks = np.linspace(0, len(names) - 1, a.frames).round().astype(int)
    rgb = [Image.open(os.path.join(SAMPLE, names[i])).convert("RGB") for i in picks]
    prev = [Image.open(os.path.join(a.demo, "preview", f"{i:06d}.png")).convert("RGB") for i in picks]
    w, h = rgb[0].size
    strip = Image.new("RGB", (a.frames * w, 2 * h), (255, 255, 255))
    for k, (im, pv) in enumerate(zip(rgb, prev)):
        strip.paste(im, (k * w, 0))
        strip.paste(pv.resize((w, h)), (k * w, h))
    est, gt = read_tum(os.path.join(a.demo, "trajectory.txt")), read_tum(os.path.join(SAMPLE, "groundtruth.txt"))
    n = min(len(est), len(gt))
    s, R, t = sim3_align(est[:n, 1:4], gt[:n, 1:4])
    aligned = (s * (R @ est[:n, 1:4].T)).T + t
    panel = top_view(aligned[:, [0, 2]], gt[:n, [1, 3]], 2 * h)
    fig = Image.new("RGB", (strip.width + panel.width, 2 * h), (255, 255, 255))
    fig.paste(strip, (0, 0))
    fig.paste(panel, (strip.width, 0))
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    fig.quantize(256).save(a.out, optimize=True)  # a palette: a third of the bytes
    print(f"make_readme_figure: {a.out} ({fig.width}x{fig.height}, {os.path.getsize(a.out)} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
