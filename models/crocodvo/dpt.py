"""Depth heads: the public CroCo DPT adapter and the linear (un-patchify) head.

Both return logits [B, 1, H, W] at input resolution; `logits_to_depth` turns them into depth.
Module names follow CroCo's DPT (act_postprocess, scratch.layer{k}_rn, scratch.refinenet{k},
head) so the converter and the runtime can address tensors by their upstream names.
"""
from __future__ import annotations

from typing import List, Optional, Sequence

import torch
from torch import nn
import torch.nn.functional as F


def logits_to_depth(logits: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Sigmoid disparity: depth = 1 / (1/max + (1/min - 1/max) * sigmoid(logit))."""
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (lo + (hi - lo) * torch.sigmoid(logits))


def tokens_to_map(x: torch.Tensor, grid_h: int, grid_w: int) -> torch.Tensor:
    """[B, N, C] row-major tokens -> [B, C, grid_h, grid_w]."""
    b, n, c = x.shape
    return x.transpose(1, 2).reshape(b, c, grid_h, grid_w)


class Upsample2x(nn.Module):
    """Parameter-free bilinear x2 (align_corners=True); a module so Sequential indices match CroCo."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)


class ResidualConvUnit(nn.Module):
    def __init__(self, ch: int):
        super().__init__()
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1, bias=True)
        self.conv2 = nn.Conv2d(ch, ch, 3, padding=1, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Not in place: the skip adds the un-rectified x.
        return self.conv2(F.relu(self.conv1(F.relu(x)))) + x


class FusionBlock(nn.Module):
    """out (+ rcu1(skip)) -> rcu2 -> bilinear x2 -> 1x1 conv."""

    def __init__(self, ch: int, has_skip: bool):
        super().__init__()
        if has_skip:  # refinenet4 has no skip input: no unused parameters for it
            self.resConfUnit1 = ResidualConvUnit(ch)
        self.resConfUnit2 = ResidualConvUnit(ch)
        self.out_conv = nn.Conv2d(ch, ch, 1, bias=True)

    def forward(self, out: torch.Tensor, skip: Optional[torch.Tensor] = None) -> torch.Tensor:
        if skip is not None:
            out = out + self.resConfUnit1(skip)
        out = self.resConfUnit2(out)
        out = F.interpolate(out, scale_factor=2, mode="bilinear", align_corners=True)
        return self.out_conv(out)


def _postprocess(i: int, cin: int, cout: int) -> nn.Sequential:
    """Hook i to 1/4, 1/8, 1/16, 1/32 of the input resolution (patch 16 grid = 1/16)."""
    layers = [nn.Conv2d(cin, cout, 1)]
    if i == 0:
        layers.append(nn.ConvTranspose2d(cout, cout, kernel_size=4, stride=4))
    elif i == 1:
        layers.append(nn.ConvTranspose2d(cout, cout, kernel_size=2, stride=2))
    elif i == 3:
        layers.append(nn.Conv2d(cout, cout, kernel_size=3, stride=2, padding=1))
    return nn.Sequential(*layers)


class DPTHead(nn.Module):
    def __init__(self, hook_dims: Sequence[int], layer_dims: Sequence[int],
                 feature_dim: int, last_dim: int):
        super().__init__()
        self.act_postprocess = nn.ModuleList(
            _postprocess(i, cin, cout) for i, (cin, cout) in enumerate(zip(hook_dims, layer_dims)))
        self.scratch = nn.Module()
        for k, ch in enumerate(layer_dims, start=1):
            setattr(self.scratch, f"layer{k}_rn", nn.Conv2d(ch, feature_dim, 3, padding=1, bias=False))
        for k in range(1, 5):
            setattr(self.scratch, f"refinenet{k}", FusionBlock(feature_dim, has_skip=k != 4))
        self.head = nn.Sequential(
            nn.Conv2d(feature_dim, feature_dim // 2, 3, padding=1),
            Upsample2x(),
            nn.Conv2d(feature_dim // 2, last_dim, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(last_dim, 1, 1),
        )

    def forward(self, hooks: List[torch.Tensor], grid_h: int, grid_w: int) -> torch.Tensor:
        """hooks: 4 token tensors [B, N, C_i] -> logits [B, 1, 16*grid_h, 16*grid_w]."""
        s = self.scratch
        maps = [post(tokens_to_map(h, grid_h, grid_w)) for post, h in zip(self.act_postprocess, hooks)]
        l1, l2, l3, l4 = (s.layer1_rn(maps[0]), s.layer2_rn(maps[1]),
                          s.layer3_rn(maps[2]), s.layer4_rn(maps[3]))
        # The stride-2 conv rounds odd grids up; crop back to the 1/16 grid before fusing.
        path = s.refinenet4(l4)[:, :, :l3.shape[2], :l3.shape[3]]
        path = s.refinenet3(path, l3)
        path = s.refinenet2(path, l2)
        path = s.refinenet1(path, l1)
        return self.head(path)


class LinearDepthHead(nn.Module):
    """Per token Linear(dec_dim -> p*p); output j = py*p + px goes to pixel (gy*p+py, gx*p+px)."""

    def __init__(self, dim: int, patch: int):
        super().__init__()
        self.patch = patch
        self.proj = nn.Linear(dim, patch * patch)

    def forward(self, tokens: torch.Tensor, grid_h: int, grid_w: int) -> torch.Tensor:
        b, p = tokens.shape[0], self.patch
        x = self.proj(tokens).reshape(b, grid_h, grid_w, p, p)
        return x.permute(0, 1, 3, 2, 4).reshape(b, 1, grid_h * p, grid_w * p)
