"""Positional encodings of the CroCo backbone: MAE 2-D sin-cos (v1) and 2-D RoPE (v2).

Both are deterministic functions of the patch grid, which is why a checkpoint trained on
another grid can be used after recomputing them (see checkpoint.load_croco_backbone).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn


def patch_positions(grid_h: int, grid_w: int) -> torch.Tensor:
    """(row, col) of every token, row-major: token t sits at (t // grid_w, t % grid_w)."""
    t = torch.arange(grid_h * grid_w, dtype=torch.long)
    return torch.stack([t // grid_w, t % grid_w], dim=1)


def _sincos_1d(dim: int, pos: np.ndarray) -> np.ndarray:
    """[len(pos), dim] = [sin(p*w_k) for k, cos(p*w_k) for k], w_k = 10000^(-k/(dim/2))."""
    omega = 1.0 / 10000.0 ** (np.arange(dim // 2, dtype=np.float64) / (dim / 2.0))
    angles = np.outer(pos.astype(np.float64), omega)
    return np.concatenate([np.sin(angles), np.cos(angles)], axis=1)


def cosine_pos_embed_2d(dim: int, grid_h: int, grid_w: int) -> torch.Tensor:
    """MAE 2-D sin-cos embedding [grid_h*grid_w, dim]: first half columns, second half rows.

    Computed in float64 and cast once to float32, as CroCo stores it in its checkpoints.
    """
    if dim % 4:
        raise ValueError(f"cosine positional embedding needs dim % 4 == 0, got {dim}")
    pos = patch_positions(grid_h, grid_w).numpy()
    emb = np.concatenate([_sincos_1d(dim // 2, pos[:, 1]), _sincos_1d(dim // 2, pos[:, 0])], axis=1)
    return torch.from_numpy(emb).float()


def _rotate_half(x: torch.Tensor) -> torch.Tensor:
    """Pairs channel i with i + d/2: (a, b) -> (-b, a)."""
    a, b = x.chunk(2, dim=-1)
    return torch.cat([-b, a], dim=-1)


class RoPE2D(nn.Module):
    """2-D rotary embedding: first half of each head rotated by the row, second by the column.

    Parameter-free; one instance is shared by every attention of the model. The cos/sin
    tables are computed in float64 and cast to the tokens' dtype so that the C++ runtime,
    which does the same, agrees to the last bit of the tables.
    """

    def __init__(self, base: float = 100.0, f0: float = 1.0):
        super().__init__()
        self.base = float(base)
        self.f0 = float(f0)

    def _cos_sin(self, pos1d: torch.Tensor, d: int, dtype: torch.dtype):
        """cos, sin of shape [..., N, d] for one axis (d = channels rotated by that axis)."""
        i = torch.arange(d // 2, dtype=torch.float64, device=pos1d.device)
        inv_freq = self.f0 / self.base ** (2.0 * i / d)
        angles = pos1d.to(torch.float64)[..., None] * inv_freq
        angles = torch.cat([angles, angles], dim=-1)
        return angles.cos().to(dtype), angles.sin().to(dtype)

    def _rotate_1d(self, x: torch.Tensor, pos1d: torch.Tensor) -> torch.Tensor:
        cos, sin = self._cos_sin(pos1d, x.shape[-1], x.dtype)
        if cos.dim() == 3:  # per-batch positions [B, N, d] -> broadcast over heads
            cos, sin = cos[:, None], sin[:, None]
        return x * cos + _rotate_half(x) * sin

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """x [B, heads, N, hd]; pos [N, 2] or [B, N, 2] as (row, col)."""
        if x.shape[-1] % 4:
            raise ValueError(f"RoPE2D needs head_dim % 4 == 0, got {x.shape[-1]}")
        x_row, x_col = x.chunk(2, dim=-1)
        return torch.cat([self._rotate_1d(x_row, pos[..., 0]),
                          self._rotate_1d(x_col, pos[..., 1])], dim=-1)

    def extra_repr(self) -> str:
        return f"base={self.base}, f0={self.f0}"
