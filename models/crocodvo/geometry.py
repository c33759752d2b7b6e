"""Rigid-motion helpers for the pose head: axis-angle (Rodrigues) to rotation matrices and back."""
from __future__ import annotations

import torch

# Below this squared angle the Taylor series is used: the closed form divides by theta.
_SMALL_THETA2 = 1e-4


def _skew(r: torch.Tensor) -> torch.Tensor:
    """[B,3] -> [B,3,3] cross-product matrix K with K v = r x v."""
    x, y, z = r.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(r.shape[:-1] + (3, 3))


def axis_angle_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """Rodrigues: R = I + a(theta) K + b(theta) K^2, a = sin(t)/t, b = (1 - cos(t))/t^2.

    theta = |r|. Stable and differentiable at 0: the closed form is evaluated on a safe
    angle only and the Taylor series (error < theta^6/5040) is used for small angles, so
    no NaN reaches the gradient through the branch that is not taken.
    """
    theta2 = (r * r).sum(-1)
    small = theta2 < _SMALL_THETA2
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = t2.sqrt()
    a_exact = torch.sin(t) / t
    b_exact = 2.0 * torch.sin(0.5 * t) ** 2 / t2  # = (1-cos t)/t^2 without cancellation
    a_taylor = 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0
    b_taylor = 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0
    a = torch.where(small, a_taylor, a_exact)[..., None, None]
    b = torch.where(small, b_taylor, b_exact)[..., None, None]
    k = _skew(r)
    eye = torch.eye(3, dtype=r.dtype, device=r.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def pose6_to_matrix(pose6: torch.Tensor) -> torch.Tensor:
    """[B,6] = (axis-angle rotation, translation) -> homogeneous [B,4,4] = [[R, t], [0, 1]]."""
    rot = axis_angle_to_matrix(pose6[:, :3])
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=pose6.dtype, device=pose6.device)
    top = torch.cat([rot, pose6[:, 3:, None]], dim=2)
    return torch.cat([top, bottom.expand(pose6.shape[0], 1, 4)], dim=1)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """[B, 3, 3] rotations -> [B, 3] axis-angle (the inverse of axis_angle_to_matrix for angles
    below pi; theta / sin(theta) -> 1 at 0 keeps small angles exact)."""
    w = 0.5 * torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    s = w.norm(dim=1)
    c = 0.5 * (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0)
    theta = torch.atan2(s, c)
    factor = torch.where(s > 1e-8, theta / s.clamp_min(1e-12), torch.ones_like(s))
    return w * factor[:, None]


def matrix_to_pose6(T: torch.Tensor) -> torch.Tensor:
    """[B, 4, 4] -> [B, 6] (axis-angle, translation), the pose head's parametrisation."""
    return torch.cat([matrix_to_axis_angle(T[:, :3, :3]), T[:, :3, 3]], 1)
