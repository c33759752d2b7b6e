"""Transformer blocks of the CroCo backbone, with optional AdaptFormer adapters.

Attribute names are those of the public CroCo state dict (enc_blocks.{i}.attn.qkv, ...), so
official checkpoints load without renaming. Attention is written out explicitly
(softmax(q k^T * scale) v): torch 1.13 has no fused kernel, and the explicit form is the
one the C++ runtime mirrors.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import nn
import torch.nn.functional as F

from .pos_embed import RoPE2D


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))  # exact (erf) GELU, as in CroCo


def _split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """[B, N, heads*hd] -> [B, heads, N, hd] (heads contiguous in the channel axis)."""
    b, n, c = x.shape
    return x.reshape(b, n, heads, c // heads).transpose(1, 2)


def _attend(q, k, v, scale: float) -> torch.Tensor:
    """softmax(q k^T * scale) v over [B, heads, N, hd]; returns [B, Nq, heads*hd]."""
    attn = torch.softmax((q @ k.transpose(-2, -1)) * scale, dim=-1)
    out = attn @ v
    b, h, n, d = out.shape
    return out.transpose(1, 2).reshape(b, n, h * d)


class Attention(nn.Module):
    """Self-attention; qkv rows are ordered q | k | v, each with heads contiguous."""

    def __init__(self, dim: int, heads: int, rope: Optional[RoPE2D] = None):
        super().__init__()
        self.heads = heads
        self.scale = (dim // heads) ** -0.5
        self.qkv = nn.Linear(dim, 3 * dim, bias=True)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope  # shared and parameter-free: adds nothing to the state dict

    def forward(self, x: torch.Tensor, pos: Optional[torch.Tensor] = None) -> torch.Tensor:
        q, k, v = (_split_heads(t, self.heads) for t in self.qkv(x).chunk(3, dim=-1))
        if self.rope is not None:
            q, k = self.rope(q, pos), self.rope(k, pos)
        return self.proj(_attend(q, k, v, self.scale))


class CrossAttention(nn.Module):
    """Attention of the query tokens over a memory; RoPE with each side's own positions."""

    def __init__(self, dim: int, heads: int, rope: Optional[RoPE2D] = None):
        super().__init__()
        self.heads = heads
        self.scale = (dim // heads) ** -0.5
        self.projq = nn.Linear(dim, dim)
        self.projk = nn.Linear(dim, dim)
        self.projv = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(self, query, key, value, qpos=None, kpos=None) -> torch.Tensor:
        q = _split_heads(self.projq(query), self.heads)
        k = _split_heads(self.projk(key), self.heads)
        v = _split_heads(self.projv(value), self.heads)
        if self.rope is not None:
            q, k = self.rope(q, qpos), self.rope(k, kpos)
        return self.proj(_attend(q, k, v, self.scale))


class Adapter(nn.Module):
    """AdaptFormer bottleneck: scale * up_proj(relu(down_proj(x))). The scale is applied here."""

    def __init__(self, dim: int, bottleneck: int, scale: float):
        super().__init__()
        self.scale = float(scale)
        self.down_proj = nn.Linear(dim, bottleneck)
        self.up_proj = nn.Linear(bottleneck, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.scale * self.up_proj(F.relu(self.down_proj(x)))


def _make_adapter(dim: int, adapter_dim: int, adapter_scale: float) -> Optional[Adapter]:
    return Adapter(dim, adapter_dim, adapter_scale) if adapter_dim > 0 else None


def _mlp_residual(x, mlp, norm, adapter):
    """x + mlp(norm(x)) [+ adapter(x)]: the adapter branch runs in parallel, on the same x."""
    out = x + mlp(norm(x))
    return out + adapter(x) if adapter is not None else out


class EncoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_dim: int, eps: float,
                 rope: Optional[RoPE2D] = None, adapter_dim: int = 0, adapter_scale: float = 0.1):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = Attention(dim, heads, rope)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, mlp_dim)
        self.adapter = _make_adapter(dim, adapter_dim, adapter_scale)

    def forward(self, x: torch.Tensor, pos: Optional[torch.Tensor] = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), pos)
        return _mlp_residual(x, self.mlp, self.norm2, self.adapter)


class DecoderBlock(nn.Module):
    """Self-attention, cross-attention over the other frame y, MLP; y is returned unchanged."""

    def __init__(self, dim: int, heads: int, mlp_dim: int, eps: float,
                 rope: Optional[RoPE2D] = None, adapter_dim: int = 0, adapter_scale: float = 0.1):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = Attention(dim, heads, rope)
        self.cross_attn = CrossAttention(dim, heads, rope)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.norm3 = nn.LayerNorm(dim, eps=eps)
        self.norm_y = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, mlp_dim)
        self.adapter = _make_adapter(dim, adapter_dim, adapter_scale)

    def forward(self, x, y, xpos=None, ypos=None):
        x = x + self.attn(self.norm1(x), xpos)
        m = self.norm_y(y)
        x = x + self.cross_attn(self.norm2(x), m, m, xpos, ypos)
        return _mlp_residual(x, self.mlp, self.norm3, self.adapter), y
