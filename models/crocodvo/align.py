"""Pose bootstrap for training: direct photometric alignment of consecutive frames.

Not in the paper. On the small CPU recipe the pose network does not learn from the photometric
loss alone (docs/TRAINING.md, "Why the first attempts collapsed"), while a free 6-vector per
pair, optimised directly on the same loss with a constant depth, does recover the motion. So
training can start from such poses (a *pose prior*):

1. `align_pairs`: for every pair of consecutive frames, a 6-vector (axis-angle, translation) is
   optimised with Adam on the two-direction photometric loss (L1 + SSIM, no mask, no other
   term) with both depths set to one constant, on images downsampled to a small size and blurred
   coarse to fine. No ground truth is used: this is classical direct visual odometry.
2. `PosePrior`: those poses, keyed by (sequence name, frame, frame + 1); a pair k frames apart
   gets the product of its k consecutive poses.
3. The trainer (TrainConfig.pose_prior) warps with the prior pose instead of the network's for
   its first pose_prior_steps steps, so the depth learns from a motion that is roughly right,
   and regresses the network's pose onto the prior (`pose_prior_loss`), so the pose head
   learns the motion the photometric gradient alone did not teach it.

The constant depth fixes the prior's translation scale (the monocular scale is free anyway);
the trainer should start the depth near it (TrainConfig.depth_init).
"""
from __future__ import annotations

from typing import Callable, Dict, List, Sequence, Tuple

import torch

from .geometry import matrix_to_pose6, pose6_to_matrix
from .losses import gaussian_blur, photometric_error
from .warp import inverse_warp

PRIOR_FORMAT = "crocodvo-pose-prior-v1"


def _photometric_per_pair(img_tgt, img_src, depth, T_src_tgt, K) -> torch.Tensor:
    """[B] mean L_p (L1 + SSIM, no mask) over each pair's valid pixels."""
    w = inverse_warp(img_src, depth, depth, T_src_tgt, K)
    lp = photometric_error(img_tgt, w.image)
    return (lp * w.valid).sum((1, 2, 3)) / w.valid.sum((1, 2, 3)).clamp_min(1.0)


def align_pairs(cur: torch.Tensor, prev: torch.Tensor, K: torch.Tensor, depth: float,
                iters: int = 60, lr: float = 3e-3, blur_sigma: float = 2.0) -> torch.Tensor:
    """T_prev_cur [B, 4, 4] for each pair (images [B, 3, H, W] in [0, 1], K [B, 3, 3] at this
    size): both directions of the photometric loss, the reverse pose the exact inverse, the blur
    falling linearly from blur_sigma to 0 over the first 80 % of the iterations. Each pair's
    loss is its own (summed, not pooled), so a pair's pose does not depend on the batch."""
    b, _, h, w = cur.shape
    pose6 = torch.zeros(b, 6, dtype=cur.dtype, requires_grad=True)
    opt = torch.optim.Adam([pose6], lr=lr)
    flat = torch.full((b, 1, h, w), float(depth), dtype=cur.dtype)
    for it in range(iters):
        sigma = max(0.0, blur_sigma * (1.0 - it / (0.8 * iters)))
        T = pose6_to_matrix(pose6)
        ic, ip = gaussian_blur(cur, sigma), gaussian_blur(prev, sigma)
        loss = 0.5 * (_photometric_per_pair(ic, ip, flat, T, K)
                      + _photometric_per_pair(ip, ic, flat, torch.linalg.inv(T), K)).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return pose6_to_matrix(pose6.detach())


def align_sequences(sequences, width: int = 80, height: int = 64, depth: float = 3.0, iters: int = 60,
                    batch: int = 64, log: Callable[[str], None] = print) -> Dict:
    """align_pairs over every consecutive pair of every sequence; returns the prior's content
    (what PosePrior(content) reads and scripts/align_pairs.py saves)."""
    from .data.common import PairDataset
    ds = PairDataset(sequences, width, height, [1], cache=False)
    poses: List[torch.Tensor] = []
    for k in range(0, len(ds), batch):
        items = [ds[i] for i in range(k, min(k + batch, len(ds)))]
        stack = {key: torch.stack([it[key] for it in items]) for key in ("cur", "prev", "K")}
        poses.append(align_pairs(stack["cur"], stack["prev"], stack["K"], depth, iters))
        log(f"aligned {min(k + batch, len(ds))}/{len(ds)} pairs")
    names = [s.name for s in sequences]
    keys = [(names[si], i, j) for si, i, j in ds.pairs]
    return {"format": PRIOR_FORMAT, "depth": float(depth), "size": [width, height], "iters": iters,
            "keys": keys, "T_prev_cur": torch.cat(poses) if poses else torch.zeros(0, 4, 4)}


class PosePrior:
    """Consecutive-frame poses; `lookup` composes them for any stride."""

    def __init__(self, content: Dict):
        if content.get("format") != PRIOR_FORMAT:
            raise ValueError(f"not a pose prior (format {content.get('format')!r}, expected {PRIOR_FORMAT!r})")
        T = content["T_prev_cur"].double()
        self.depth = float(content["depth"])
        self.steps: Dict[Tuple[str, int], torch.Tensor] = {}
        for (name, i, j), Tij in zip(content["keys"], T):
            if j != i + 1:
                raise ValueError(f"pose prior entry {name} {i}->{j} is not between consecutive frames")
            self.steps[(str(name), int(i))] = Tij
        six = matrix_to_pose6(T) if len(T) else torch.ones(1, 6, dtype=torch.float64)
        # Typical magnitudes, to weigh rotation and translation errors alike in pose_prior_loss.
        self.rot_scale = float(six[:, :3].abs().mean().clamp_min(1e-6))
        self.trans_scale = float(six[:, 3:].abs().mean().clamp_min(1e-6))

    @staticmethod
    def load(path: str) -> "PosePrior":
        return PosePrior(torch.load(path, map_location="cpu"))

    def lookup(self, name: str, i: int, j: int) -> torch.Tensor:
        """T_prev_cur [4, 4] of frames i (prev) and j > i (cur)."""
        T = torch.eye(4, dtype=torch.float64)
        for k in range(i, j):
            step = self.steps.get((name, k))
            if step is None:
                raise KeyError(f"pose prior has no pose for {name} frames {k}->{k + 1}")
            T = T @ step
        return T.float()

    def lookup_batch(self, names: Sequence[str], index: torch.Tensor) -> torch.Tensor:
        """[B, 4, 4] for a batch's 'index' rows (sequence, prev, cur)."""
        return torch.stack([self.lookup(names[int(s)], int(i), int(j)) for s, i, j in index.tolist()])


def pose_prior_loss(pose6_cur: torch.Tensor, pose6_prev: torch.Tensor, prior_T_prev_cur: torch.Tensor,
                    prior: PosePrior) -> torch.Tensor:
    """Mean L1 distance of the network's poses for (cur, prev) and (prev, cur) to the prior's
    T_prev_cur and its inverse, rotation and translation each divided by the prior's typical
    magnitude (so 1 means errors as large as the motion itself)."""
    target_cur = matrix_to_pose6(prior_T_prev_cur)
    target_prev = matrix_to_pose6(torch.linalg.inv(prior_T_prev_cur))

    def dist(p, t):
        return ((p[:, :3] - t[:, :3]).abs().mean() / prior.rot_scale
                + (p[:, 3:] - t[:, 3:]).abs().mean() / prior.trans_scale)

    return 0.25 * (dist(pose6_cur, target_cur) + dist(pose6_prev, target_prev))

