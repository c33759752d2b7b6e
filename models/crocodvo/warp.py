"""Inverse warping between two views of a monocular pair (the geometry of the training losses).

Conventions (docs/MODEL.md): a pixel (u, v) is the centre of column u, row v; its ray is
K^-1 (u, v, 1). Depth is z in the camera frame. Poses are T_src_tgt, the target camera's pose
in the source camera's frame: X_src = R X_tgt + t. For the model's output on (cur, prev) the
target is cur and the source is prev: pose = T_prev_cur.

`inverse_warp` lifts every target pixel with the target's depth, moves it into the source
camera, projects it, and samples the source image and the source's depth there:

    X_src  = R D_tgt(p) K^-1 p + t          p' = K X_src / z_src
    I^(p)  = I_src(p')                       D^'(p) = z_src (the projected depth)
    D'(p)  = D_src(p')                       V = { p : z_src > eps, p' inside the image }

Sampling is bilinear, with `grid_sample(align_corners=True)`: with that convention the
normalised coordinate -1 is the centre of pixel 0 and +1 the centre of pixel W-1, which is the
pixel-centre convention above. Points outside V get border values (finite, so no NaN reaches
the gradient) and are removed by the mask.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

# A point must lie at least this far in front of the source camera to count as projected.
MIN_PROJECTED_DEPTH = 1e-3
# Projections this close outside the border pixels' centres still count as inside (rounding).
BORDER_TOLERANCE = 1e-3


class WarpResult(NamedTuple):
    image: torch.Tensor           # [B, C, H, W] the source image sampled at p' (I^)
    projected_depth: torch.Tensor  # [B, 1, H, W] z of the target's points in the source camera (D^')
    sampled_depth: torch.Tensor    # [B, 1, H, W] the source's depth sampled at p' (D')
    valid: torch.Tensor            # [B, 1, H, W] float 0/1, the set V
    coords: torch.Tensor           # [B, 2, H, W] p' = (u', v') in source pixels


def pixel_grid(height: int, width: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """[3, H*W] homogeneous pixel centres (u, v, 1), row-major (index = v * W + u)."""
    v, u = torch.meshgrid(torch.arange(height, dtype=dtype, device=device),
                          torch.arange(width, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(height * width, dtype=dtype, device=device)])


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """depth [B, 1, H, W], K [B, 3, 3] -> camera points [B, 3, H*W] (X = D K^-1 p)."""
    b, _, h, w = depth.shape
    rays = torch.linalg.inv(K) @ pixel_grid(h, w, depth.dtype, depth.device)  # [B, 3, HW]
    return rays * depth.reshape(b, 1, h * w)


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """T [B, 4, 4] (X_dst = R X + t), points [B, 3, N] -> [B, 3, N]."""
    return T[:, :3, :3] @ points + T[:, :3, 3:4]


def project(points: torch.Tensor, K: torch.Tensor):
    """Camera points [B, 3, N] -> (pixel coords [B, 2, N], z [B, 1, N]). z is clamped away
    from 0 for the division only; validity is decided on the unclamped z."""
    z = points[:, 2:3]
    uvw = K @ points
    safe = torch.where(z.abs() < MIN_PROJECTED_DEPTH, torch.full_like(z, MIN_PROJECTED_DEPTH), z)
    return uvw[:, :2] / safe, z


def sample(image: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """Bilinear sample of image [B, C, H, W] at pixel coords [B, 2, H, W] (pixel centres)."""
    _, _, h, w = image.shape
    gx = coords[:, 0] * (2.0 / max(w - 1, 1)) - 1.0
    gy = coords[:, 1] * (2.0 / max(h - 1, 1)) - 1.0
    grid = torch.stack([gx, gy], dim=-1)
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=True)


def inverse_warp(src_image: torch.Tensor, src_depth: torch.Tensor, tgt_depth: torch.Tensor,
                 T_src_tgt: torch.Tensor, K: torch.Tensor) -> WarpResult:
    """Synthesises the target view from the source view (see the module docstring).

    src_image [B, C, H, W], src_depth and tgt_depth [B, 1, H, W], T_src_tgt [B, 4, 4] with
    X_src = R X_tgt + t, K [B, 3, 3] (or [3, 3]) for both views.
    """
    b, _, h, w = tgt_depth.shape
    if K.dim() == 2:
        K = K.expand(b, 3, 3)
    K = K.to(tgt_depth.dtype)
    T_src_tgt = T_src_tgt.to(tgt_depth.dtype)
    pts_src = transform_points(T_src_tgt, backproject(tgt_depth, K))
    uv, z = project(pts_src, K)
    coords = uv.reshape(b, 2, h, w)
    z = z.reshape(b, 1, h, w)
    u, v = coords[:, 0:1], coords[:, 1:2]
    tol = BORDER_TOLERANCE
    valid = ((z > MIN_PROJECTED_DEPTH) & (u >= -tol) & (u <= w - 1 + tol)
             & (v >= -tol) & (v <= h - 1 + tol))
    image = sample(src_image, coords)
    sampled = sample(src_depth, coords)
    return WarpResult(image, z, sampled, valid.to(tgt_depth.dtype), coords)
