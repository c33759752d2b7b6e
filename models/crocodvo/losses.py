"""The self-supervised finetuning losses of CroCo-DVO (the paper's Section 3.2).

For a pair (I, I') with depths D, D' and the relative pose, one direction of the loss warps
the source view I' into the target view I (warp.inverse_warp) and computes, over the valid
projected pixels V:

    D_diff = |D^' - D'| / (D^' + D')                       geometric inconsistency, in [0, 1]
    L_g    = mean_V D_diff
    m_s    = 1 - D_diff                                     self-discovered mask
    L_p    = (1 - l) |I - I^|_1 + l (1 - SSIM(I, I^)) / 2   l = 0.85, 3x3 SSIM
    L_p^m  = mean_V (m_s * L_p)
    L_s    = edge-aware smoothness of the target's depth (below)
    L      = L_p^m + 0.5 L_g + 0.1 L_s

`pair_loss` evaluates both directions of a pair (cur <- prev with the model's output for
(cur, prev), prev <- cur with its output for (prev, cur)) and averages them, so the total has
the scale of the one-direction formula.

Choices the paper leaves open (documented in docs/TRAINING.md):
* Images are RGB in [0, 1] (not ImageNet-normalised). |.|_1 and SSIM are averaged over the
  three channels; the per-pixel L1 term is clamped to [0, 1] and (1 - SSIM)/2 to [0, 1].
* SSIM uses 3x3 mean filters on reflection-padded images with C1 = 0.01^2, C2 = 0.03^2
  (Monodepth2's / SC-Depth's form).
* Smoothness: L_s = mean_p (e^{-|dI|} |d d~|)^2 over both image axes (x and y terms summed),
  where d~ = (1/D) / mean(1/D) is the disparity normalised by its per-image mean (SC-Depth's
  normalisation) and |dI| is the channel-mean absolute image gradient. The normalisation makes
  L_s invariant to the unknown monocular scale: on raw depth, L_s would reward shrinking the
  whole scene (a scale drift towards the depth bound) instead of smoothing it. The mean
  instead of the paper's sum keeps the weight 0.1 meaningful at any resolution. `power=1`
  gives SC-Depth's non-squared variant.
* The mask m_s is not detached (as in SC-Depth); `detach_mask=True` stops its gradient.

Not in the paper, off by default: `gaussian_blur` lets the trainer compute the loss on blurred
copies of both images early in training (coarse to fine, `TrainConfig.photo_blur_sigma`). On the
small synthetic CPU recipe the photometric gradient at zero motion points away from the true pose
for frames 2-4 apart (fine textures alias beyond a pixel or two of motion); a 4 px blur makes it
agree with the true rotation in about 90% of pairs (docs/TRAINING.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, NamedTuple, Optional

import torch
import torch.nn.functional as F

from .warp import WarpResult, inverse_warp

SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2


@dataclass(frozen=True)
class LossWeights:
    ssim: float = 0.85        # lambda in L_p
    geometry: float = 0.5     # beta
    smoothness: float = 0.1   # gamma
    smooth_power: int = 2     # 2: the paper's squared form; 1: SC-Depth's
    detach_mask: bool = False


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM [B, C, H, W] with 3x3 windows (reflection padding keeps the size)."""
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return num / den


def gaussian_blur(img: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of [B, C, H, W] (radius ceil(3 sigma), replicated borders, the
    size kept); sigma <= 0 returns img itself."""
    if sigma <= 0:
        return img
    radius = max(1, int(math.ceil(3.0 * sigma)))
    t = torch.arange(-radius, radius + 1, dtype=img.dtype, device=img.device)
    g = torch.exp(-0.5 * (t / sigma) ** 2)
    g = g / g.sum()
    c = img.shape[1]
    x = F.pad(img, (radius, radius, 0, 0), mode="replicate")
    x = F.conv2d(x, g.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    x = F.pad(x, (0, 0, radius, radius), mode="replicate")
    return F.conv2d(x, g.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)


def photometric_error(img: torch.Tensor, warped: torch.Tensor, ssim_weight: float = 0.85) -> torch.Tensor:
    """L_p per pixel [B, 1, H, W]: (1 - l) |I - I^|_1 + l (1 - SSIM) / 2, channel means."""
    l1 = (img - warped).abs().clamp(0.0, 1.0).mean(1, keepdim=True)
    dssim = ((1.0 - ssim(img, warped)) * 0.5).clamp(0.0, 1.0).mean(1, keepdim=True)
    return (1.0 - ssim_weight) * l1 + ssim_weight * dssim


def depth_inconsistency(projected: torch.Tensor, sampled: torch.Tensor) -> torch.Tensor:
    """D_diff = |D^' - D'| / (D^' + D'), clamped to [0, 1] (D^' <= 0 only occurs outside V)."""
    return ((projected - sampled).abs() / (projected + sampled).clamp_min(1e-7)).clamp(0.0, 1.0)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of x over the pixels where mask is 1 (all images of the batch pooled)."""
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def _gradients(x: torch.Tensor):
    return x[:, :, :, 1:] - x[:, :, :, :-1], x[:, :, 1:, :] - x[:, :, :-1, :]


def smoothness_loss(depth: torch.Tensor, img: torch.Tensor, power: int = 2) -> torch.Tensor:
    """Edge-aware smoothness of mean-normalised disparity (see the module docstring)."""
    disp = 1.0 / depth
    disp = disp / disp.mean(dim=(2, 3), keepdim=True).clamp_min(1e-7)
    dx, dy = _gradients(disp)
    ix, iy = _gradients(img)
    wx = torch.exp(-ix.abs().mean(1, keepdim=True))
    wy = torch.exp(-iy.abs().mean(1, keepdim=True))
    return (wx * dx.abs()).pow(power).mean() + (wy * dy.abs()).pow(power).mean()


class DirectionLoss(NamedTuple):
    total: torch.Tensor
    photometric: torch.Tensor   # L_p^m
    geometric: torch.Tensor     # L_g
    smoothness: torch.Tensor    # L_s
    photometric_unmasked: torch.Tensor  # mean_V L_p (for logging)
    valid_fraction: torch.Tensor
    d_diff: torch.Tensor        # [B, 1, H, W]
    mask: torch.Tensor          # m_s [B, 1, H, W]
    warp: WarpResult


def direction_loss(img_tgt: torch.Tensor, img_src: torch.Tensor, depth_tgt: torch.Tensor,
                   depth_src: torch.Tensor, T_src_tgt: torch.Tensor, K: torch.Tensor,
                   weights: LossWeights = LossWeights()) -> DirectionLoss:
    """The loss of synthesising the target view from the source view.

    img_* [B, 3, H, W] in [0, 1]; depth_* [B, 1, H, W]; T_src_tgt [B, 4, 4] with
    X_src = R X_tgt + t; K [B, 3, 3] or [3, 3] at this resolution.
    """
    w = inverse_warp(img_src, depth_src, depth_tgt, T_src_tgt, K)
    d_diff = depth_inconsistency(w.projected_depth, w.sampled_depth)
    mask = 1.0 - (d_diff.detach() if weights.detach_mask else d_diff)
    lp = photometric_error(img_tgt, w.image, weights.ssim)
    l_pm = masked_mean(mask * lp, w.valid)
    l_g = masked_mean(d_diff, w.valid)
    l_s = smoothness_loss(depth_tgt, img_tgt, weights.smooth_power)
    total = l_pm + weights.geometry * l_g + weights.smoothness * l_s
    with torch.no_grad():
        lp_plain = masked_mean(lp, w.valid)
        frac = w.valid.mean()
    return DirectionLoss(total, l_pm, l_g, l_s, lp_plain, frac, d_diff, mask, w)


def pair_loss(img_cur: torch.Tensor, img_prev: torch.Tensor, depth_cur: torch.Tensor,
              depth_prev: torch.Tensor, T_prev_cur: torch.Tensor, T_cur_prev: torch.Tensor,
              K: torch.Tensor, weights: LossWeights = LossWeights()) -> Dict[str, torch.Tensor]:
    """Both directions of a pair, averaged.

    depth_cur and T_prev_cur: the model's output for (cur, prev); depth_prev and T_cur_prev:
    its output for (prev, cur). Returns 'loss' (to backpropagate) and the detached terms.
    """
    a = direction_loss(img_cur, img_prev, depth_cur, depth_prev, T_prev_cur, K, weights)
    b = direction_loss(img_prev, img_cur, depth_prev, depth_cur, T_cur_prev, K, weights)
    out = {"loss": 0.5 * (a.total + b.total)}
    for key in ("photometric", "geometric", "smoothness", "photometric_unmasked", "valid_fraction"):
        out[key] = (0.5 * (getattr(a, key) + getattr(b, key))).detach()
    return out


def model_pair_loss(out_cur, out_prev, img_cur: torch.Tensor, img_prev: torch.Tensor,
                    K: torch.Tensor, weights: LossWeights = LossWeights()) -> Dict[str, torch.Tensor]:
    """pair_loss on two DVOOutputs: out_cur = model(cur, prev), out_prev = model(prev, cur)."""
    return pair_loss(img_cur, img_prev, out_cur.depth, out_prev.depth, out_cur.pose, out_prev.pose,
                     K, weights)
