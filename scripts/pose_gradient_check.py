#!/usr/bin/env -S /usr/bin/python3
"""Does the photometric loss point a pose network the right way? (docs/TRAINING.md)

For pairs of TUM-layout sequences with ground-truth depth and poses, the pair loss of
crocodvo.losses is evaluated at zero motion with the ground-truth depth of both frames, and its
gradient with respect to the 6-DoF pose compared with the true pose: the share of pairs whose
yaw gradient has the true yaw's sign, and the mean cosine of the rotation and translation parts.
A value well below 50% (or a negative cosine) means gradient descent from zero motion starts the
wrong way. Optionally both images are Gaussian-blurred first (losses.gaussian_blur), as the
trainer's photo_blur_sigma does.

    scripts/pose_gradient_check.py SEQ_DIR [SEQ_DIR ...] [--strides 1 2 4] [--blur 0 4]
                                   [--pairs 32] [--width 160 --height 128]
"""
from __future__ import annotations

import argparse
import os
import sys

import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models"))
from crocodvo.data import PairDataset, load_tum_sequence  # noqa: E402
from crocodvo.data.common import resize_depth  # noqa: E402
from crocodvo.geometry import pose6_to_matrix  # noqa: E402
from crocodvo.losses import LossWeights, gaussian_blur, pair_loss  # noqa: E402

PHOTOMETRIC_ONLY = LossWeights(geometry=0.0, smoothness=0.0)


def rotation_vector(R: torch.Tensor) -> torch.Tensor:
    """[B, 3, 3] -> [B, 3] axis-angle (angles well below pi here)."""
    angle = torch.acos(((R.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1))
    axis = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    return axis * (angle / (2 * torch.sin(angle).clamp_min(1e-9)))[:, None]


def batch_of(ds: PairDataset, count: int):
    step = max(1, len(ds) // count)
    idx = list(range(0, len(ds), step))[:count]
    items = [ds[i] for i in idx]
    prev_depth = []
    for i in idx:
        si, p, _ = ds.pairs[i]
        prev_depth.append(resize_depth(ds.sequences[si].read_depth(p), ds.width, ds.height))
    stack = lambda key: torch.stack([it[key] for it in items])
    return stack("cur"), stack("prev"), stack("depth_cur"), torch.stack(prev_depth), stack("K"), stack("pose_prev_cur")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequences", nargs="+")
    ap.add_argument("--strides", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--blur", type=float, nargs="+", default=[0.0, 4.0], help="Gaussian sigmas in pixels")
    ap.add_argument("--pairs", type=int, default=32, help="pairs per stride")
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=128)
    args = ap.parse_args()
    torch.set_num_threads(1)
    seqs = [load_tum_sequence(s) for s in args.sequences]
    for stride in args.strides:
        ds = PairDataset(seqs, args.width, args.height, strides=[stride], with_depth=True)
        cur, prev, d_cur, d_prev, K, T = batch_of(ds, args.pairs)
        valid = (d_cur > 0) & (d_prev > 0)
        d_cur, d_prev = d_cur.clamp_min(1e-3), d_prev.clamp_min(1e-3)  # holes: any depth (few pixels)
        true6 = torch.cat([rotation_vector(T[:, :3, :3].double()).float(), T[:, :3, 3].float()], 1)
        for sigma in args.blur:
            pose_cur = torch.zeros(len(cur), 6, requires_grad=True)
            pose_prev = torch.zeros(len(cur), 6, requires_grad=True)
            loss = pair_loss(gaussian_blur(cur, sigma), gaussian_blur(prev, sigma), d_cur, d_prev,
                             pose6_to_matrix(pose_cur), pose6_to_matrix(pose_prev), K[0], PHOTOMETRIC_ONLY)["loss"]
            loss.backward()
            descent = -pose_cur.grad
            cos_rot = F.cosine_similarity(descent[:, :3], true6[:, :3]).mean()
            cos_trans = F.cosine_similarity(descent[:, 3:], true6[:, 3:]).mean()
            yaw = (torch.sign(descent[:, 1]) == torch.sign(true6[:, 1])).float().mean()
            print(f"stride {stride} blur {sigma:g} px: {len(cur)} pairs, yaw sign right {100 * yaw:.0f}%, "
                  f"cos rotation {cos_rot:.2f}, cos translation {cos_trans:.2f}, "
                  f"valid depth {100 * valid.float().mean():.0f}%", flush=True)
    return 0


if __name__ == "__main__":
    from crocodvo.errors import run_cli
    sys.exit(run_cli("pose_gradient_check", lambda argv: main()))
