"""Training-time augmentation that keeps the geometry of a pair exact.

Mirroring a pair left-right is the one augmentation here: it shows the depth network rooms it
has not seen (a room and its mirror image have different layouts) while every quantity the loss
uses stays consistent, so the self-supervised loss of a mirrored pair is the loss of the pair
itself (tests/python/test_augment.py checks that on a rendered pair with its true depth and pose).

With pixel centres at integer coordinates (crocodvo.warp), mirroring maps the column u to
W - 1 - u. A camera point X = (x, y, z) projects to u = fx x / z + cx, so the mirrored image is the
image of the mirrored point F X, F = diag(-1, 1, 1), through the intrinsics with cx -> W - 1 - cx.
Both cameras of a pair see the mirrored scene, so a relative pose T (4x4, any direction) becomes
F T F: the rotation's axis mirrors, the translation's x changes sign.
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch

_MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))


def mirror_intrinsics(K: torch.Tensor, width: int) -> torch.Tensor:
    """[B,3,3] intrinsics of the left-right mirrored images (cx -> width - 1 - cx)."""
    out = K.clone()
    out[..., 0, 2] = (width - 1) - K[..., 0, 2]
    return out


def mirror_pose(T: torch.Tensor) -> torch.Tensor:
    """[B,4,4] relative pose between two cameras whose images are both mirrored: F T F."""
    F = _MIRROR.to(dtype=T.dtype, device=T.device)
    return F @ T @ F


def mirror_pairs(which: torch.Tensor, cur: torch.Tensor, prev: torch.Tensor, K: torch.Tensor,
                 T_prev_cur: Optional[torch.Tensor] = None
                 ) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, Optional[torch.Tensor]]:
    """Mirror left-right the pairs where `which` ([B] bool) is set; the others are unchanged.

    cur, prev: [B,C,H,W] images; K: [B,3,3]; T_prev_cur: [B,4,4] or None (no prior pose).
    """
    if which.shape != cur.shape[:1]:
        raise ValueError(f"mirror_pairs: which has shape {tuple(which.shape)}, the batch {cur.shape[0]}")
    width = cur.shape[-1]
    pick = which.to(cur.device)
    img = pick.view(-1, 1, 1, 1)
    cur = torch.where(img, cur.flip(-1), cur)
    prev = torch.where(img, prev.flip(-1), prev)
    K = torch.where(pick.view(-1, 1, 1), mirror_intrinsics(K, width), K)
    if T_prev_cur is not None:
        T_prev_cur = torch.where(pick.view(-1, 1, 1), mirror_pose(T_prev_cur), T_prev_cur)
    return cur, prev, K, T_prev_cur


def mirror_draw(prob: float, batch: int, seed: int, step: int, rank: int) -> torch.Tensor:
    """Which of a step's pairs to mirror: [batch] bool, each with probability `prob`.

    A generator of its own, seeded by (seed, step, rank), so that turning the augmentation on
    draws nothing from the global generators (runs without it stay bit for bit as they were) and a
    resumed run draws what the uninterrupted one would have.
    """
    if not 0.0 <= prob <= 1.0:
        raise ValueError(f"mirror probability {prob} is not in [0, 1]")
    g = torch.Generator().manual_seed((seed * 1_000_003 + step) * 1_009 + rank)
    return torch.rand(batch, generator=g) < prob
