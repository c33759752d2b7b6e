"""Camera frames (uint8 HWC) to the network's normalised NCHW float input.

The C++ runtime implements the same steps in the same order; keep them in sync.
"""
from __future__ import annotations

from typing import Union

import numpy as np
import torch
import torch.nn.functional as F

from .config import DVOConfig

ImageLike = Union[np.ndarray, torch.Tensor]


def images_to_tensor(images: ImageLike, cfg: DVOConfig, bgr: bool = False) -> torch.Tensor:
    """uint8 [B,H,W,3] or [H,W,3] -> float32 [B,3,img_height,img_width].

    Steps: channels to RGB, /255, bilinear resize (align_corners=False, no antialias) when
    the size differs from the config's, then (x - mean) / std per channel.
    """
    x = torch.as_tensor(np.ascontiguousarray(images) if isinstance(images, np.ndarray) else images)
    if x.dtype != torch.uint8:
        raise ValueError(f"images must be uint8, got {x.dtype}")
    if x.dim() == 3:
        x = x[None]
    if x.dim() != 4 or x.shape[-1] != 3:
        raise ValueError(f"images must be [B,H,W,3] or [H,W,3], got {list(x.shape)}")
    if bgr:
        x = x.flip(-1)
    x = x.permute(0, 3, 1, 2).to(torch.float32) / 255.0
    size = (cfg.img_height, cfg.img_width)
    if tuple(x.shape[2:]) != size:
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=False)
    mean = torch.tensor(cfg.mean, dtype=torch.float32).view(1, 3, 1, 1)
    std = torch.tensor(cfg.std, dtype=torch.float32).view(1, 3, 1, 1)
    return ((x - mean) / std).contiguous()
