"""CroCo pretraining: masked cross-view completion (Weinzaepfel et al., 2022), small scale.

For a pair of views (I1, I2) of a scene: mask `mask_ratio` (0.9) of I1's patches at random
(per image, an exact count: n_masked = int(mask_ratio * N)), encode the visible patches of I1
and all of I2 with the shared encoder, embed both into the decoder width, put `mask_token` at
the masked positions of I1, decode I1's tokens cross-attending to I2, and predict every
patch's pixels with `prediction_head` (Linear dec_dim -> patch * patch * 3). The loss is the
MSE on the masked patches only; the target is I1 (ImageNet-normalised, as the network input),
optionally normalised per patch (`norm_pix_loss`: mean 0 / std 1 over the patch's pixels).

Patch pixel order (CroCo's patchify): patch (gy, gx) -> its 16 x 16 x 3 values in (row, col,
channel) order, channels fastest.

`CroCoPretrainNet` uses the backbone modules of crocodvo.model with CroCo's state-dict names
plus `mask_token` [1, 1, dec_dim] and `prediction_head.{weight,bias}`, so
`save_pretrain_checkpoint` writes {'model', 'croco_kwargs'} - the layout of the official v2
releases - and `checkpoint.load_croco_backbone` / the converter / `train.py
--croco-checkpoint` read it like an official CroCo file.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Dict, List, Optional, Tuple

import torch
from torch import nn

from .config import DVOConfig, config_to_dict, get_config
from .model import CroCoDVO

BACKBONE_MODULES = ("patch_embed", "enc_blocks", "enc_norm", "decoder_embed", "dec_blocks", "dec_norm")


def patchify(img: torch.Tensor, p: int) -> torch.Tensor:
    """[B, 3, H, W] -> [B, N, p*p*3] (row-major patches, (row, col, channel) inside)."""
    b, c, h, w = img.shape
    x = img.reshape(b, c, h // p, p, w // p, p)
    return x.permute(0, 2, 4, 3, 5, 1).reshape(b, (h // p) * (w // p), p * p * c)


def unpatchify(x: torch.Tensor, p: int, h: int, w: int) -> torch.Tensor:
    b, n, _ = x.shape
    x = x.reshape(b, h // p, w // p, p, p, 3)
    return x.permute(0, 5, 1, 3, 2, 4).reshape(b, 3, h, w)


def random_masks(b: int, n: int, mask_ratio: float, generator: Optional[torch.Generator] = None,
                 device=None) -> torch.Tensor:
    """[B, N] bool, True = masked; exactly int(mask_ratio * N) per row (CroCo's RandomMask)."""
    n_mask = int(mask_ratio * n)
    noise = torch.rand(b, n, generator=generator)
    order = noise.argsort(dim=1)
    masks = torch.zeros(b, n, dtype=torch.bool)
    masks.scatter_(1, order[:, :n_mask], True)
    return masks.to(device) if device is not None else masks


class CroCoPretrainNet(nn.Module):
    def __init__(self, cfg: DVOConfig, mask_ratio: float = 0.9, norm_pix_loss: bool = False):
        super().__init__()
        cfg = cfg.replace(adapter_dim=0)  # a CroCo backbone has no adapters
        base = CroCoDVO(cfg)
        self.cfg = cfg
        self.mask_ratio = float(mask_ratio)
        self.norm_pix_loss = bool(norm_pix_loss)
        self.cosine = base.cosine
        for name in BACKBONE_MODULES:
            setattr(self, name, getattr(base, name))
        if self.cosine:
            self.register_buffer("enc_pos_embed", base.enc_pos_embed.clone())
            self.register_buffer("dec_pos_embed", base.dec_pos_embed.clone())
        self.register_buffer("positions", base.positions.clone(), persistent=False)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.dec_dim))
        self.prediction_head = nn.Linear(cfg.dec_dim, cfg.patch_size ** 2 * 3)
        nn.init.normal_(self.mask_token, std=0.02)
        nn.init.xavier_uniform_(self.prediction_head.weight)
        nn.init.zeros_(self.prediction_head.bias)

    def encode(self, img: torch.Tensor, masks: Optional[torch.Tensor] = None):
        """Encoder on all patches, or on the visible ones (masks True = dropped)."""
        x = self.patch_embed(img)
        if self.cosine:
            x = x + self.enc_pos_embed
        b, n, c = x.shape
        pos = self.positions.expand(b, n, 2)
        if masks is not None:
            keep = (~masks).nonzero(as_tuple=False)[:, 1].reshape(b, -1)  # sorted per row
            x = torch.gather(x, 1, keep[..., None].expand(-1, -1, c))
            pos = torch.gather(pos, 1, keep[..., None].expand(-1, -1, 2))
        for blk in self.enc_blocks:
            x = blk(x, pos)
        return self.enc_norm(x), pos

    def decode(self, feat1: torch.Tensor, masks: torch.Tensor, feat2: torch.Tensor) -> torch.Tensor:
        f1 = self.decoder_embed(feat1)
        f2 = self.decoder_embed(feat2)
        b, n = masks.shape
        full = self.mask_token.expand(b, n, f1.shape[-1]).clone()
        full[~masks] = f1.reshape(-1, f1.shape[-1])
        if self.cosine:
            full = full + self.dec_pos_embed
            f2 = f2 + self.dec_pos_embed
        pos = self.positions
        for blk in self.dec_blocks:
            full, f2 = blk(full, f2, pos, pos)
        return self.dec_norm(full)

    def forward(self, img1: torch.Tensor, img2: torch.Tensor, masks: Optional[torch.Tensor] = None,
                generator: Optional[torch.Generator] = None):
        """Normalised images [B, 3, H, W] -> (prediction [B, N, p*p*3], masks [B, N], loss)."""
        b = img1.shape[0]
        n = self.cfg.num_patches
        if masks is None:
            masks = random_masks(b, n, self.mask_ratio, generator, img1.device)
        feat1, _ = self.encode(img1, masks)
        feat2, _ = self.encode(img2)
        pred = self.prediction_head(self.decode(feat1, masks, feat2))
        target = patchify(img1, self.cfg.patch_size)
        if self.norm_pix_loss:
            mean = target.mean(-1, keepdim=True)
            var = target.var(-1, keepdim=True)
            target = (target - mean) / (var + 1e-6) ** 0.5
        per_patch = ((pred - target) ** 2).mean(-1)
        m = masks.to(per_patch.dtype)
        loss = (per_patch * m).sum() / m.sum().clamp_min(1.0)
        return pred, masks, loss

    def croco_kwargs(self) -> Dict[str, Any]:
        cfg = self.cfg
        enc_ratio = cfg.enc_mlp_dim / cfg.enc_dim
        dec_ratio = cfg.dec_mlp_dim / cfg.dec_dim
        if abs(enc_ratio - dec_ratio) > 1e-9:
            raise ValueError("croco_kwargs has one mlp_ratio: encoder and decoder MLP ratios differ")
        return dict(img_size=[cfg.img_height, cfg.img_width], patch_size=cfg.patch_size,
                    mask_ratio=self.mask_ratio, enc_embed_dim=cfg.enc_dim, enc_depth=cfg.enc_depth,
                    enc_num_heads=cfg.enc_heads, dec_embed_dim=cfg.dec_dim, dec_depth=cfg.dec_depth,
                    dec_num_heads=cfg.dec_heads, mlp_ratio=enc_ratio, norm_im2_in_dec=True,
                    pos_embed=cfg.pos_embed)


def save_pretrain_checkpoint(path: str, net: CroCoPretrainNet, **extra) -> None:
    """{'model', 'croco_kwargs', 'pretrain_dvo_config', **extra} (the v2 release layout)."""
    torch.save({"model": net.state_dict(), "croco_kwargs": net.croco_kwargs(),
                "pretrain_dvo_config": config_to_dict(net.cfg), **extra}, path)


@dataclass
class PretrainConfig:
    model_config: str = "crocodvo-small"
    model_overrides: Dict[str, Any] = field(default_factory=dict)
    dataset: str = "synthetic"
    data_root: Optional[str] = None
    strides: List[int] = field(default_factory=lambda: [3, 6, 9])  # view pairs further apart
    mask_ratio: float = 0.9
    norm_pix_loss: bool = False
    steps: int = 1000
    batch_size: int = 8
    lr: float = 1.5e-4
    weight_decay: float = 0.05
    betas: Tuple[float, float] = (0.9, 0.95)
    warmup_steps: int = 50
    seed: int = 0
    log_every: int = 20
    out: str = "runs/pretrain/croco_pretrain.pth"
    threads: Optional[int] = None


def pretrain(pc: PretrainConfig, dataset=None, log=print) -> Dict[str, Any]:
    """Runs the objective on pairs of a PairDataset (cur, prev as the two views)."""
    from .data import PairDataset, load_sequences
    if pc.threads:
        torch.set_num_threads(pc.threads)
    torch.manual_seed(pc.seed)
    cfg = get_config(pc.model_config, "dvo+dpt", **pc.model_overrides)
    net = CroCoPretrainNet(cfg, pc.mask_ratio, pc.norm_pix_loss)
    if dataset is None:
        seqs = load_sequences(pc.dataset, pc.data_root)
        dataset = PairDataset(seqs, cfg.img_width, cfg.img_height, pc.strides, cache=True)
    decay = [p for p in net.parameters() if p.dim() >= 2]
    other = [p for p in net.parameters() if p.dim() < 2]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": pc.weight_decay},
                             {"params": other, "weight_decay": 0.0}], lr=pc.lr, betas=tuple(pc.betas))
    g = torch.Generator().manual_seed(pc.seed)
    mean = torch.tensor(cfg.mean).view(1, 3, 1, 1)
    std = torch.tensor(cfg.std).view(1, 3, 1, 1)
    history, t0, step = [], time.time(), 0
    log_path = os.path.splitext(pc.out)[0] + "_metrics.jsonl"
    os.makedirs(os.path.dirname(os.path.abspath(pc.out)), exist_ok=True)
    while step < pc.steps:
        order = torch.randperm(len(dataset), generator=g).tolist()
        for k in range(0, len(order) - pc.batch_size + 1, pc.batch_size):
            items = [dataset[i] for i in order[k:k + pc.batch_size]]
            img1 = (torch.stack([it["cur"] for it in items]) - mean) / std
            img2 = (torch.stack([it["prev"] for it in items]) - mean) / std
            lr = pc.lr * min(1.0, (step + 1) / max(1, pc.warmup_steps))
            lr *= 0.5 * (1 + math.cos(math.pi * min(1.0, step / max(1, pc.steps))))
            for grp in opt.param_groups:
                grp["lr"] = lr
            _, _, loss = net(img1, img2, generator=g)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            history.append(float(loss))
            if step % pc.log_every == 0 or step == pc.steps:
                rec = {"step": step, "loss": sum(history[-pc.log_every:]) / len(history[-pc.log_every:]),
                       "lr": lr, "elapsed_s": time.time() - t0}
                with open(log_path, "a") as f:
                    f.write(json.dumps(rec) + "\n")
                log(f"pretrain step {step}/{pc.steps} loss {rec['loss']:.4f} lr {lr:.2e}")
            if step >= pc.steps:
                break
    save_pretrain_checkpoint(pc.out, net, step=step, pretrain_config=asdict(pc))
    return {"checkpoint": pc.out, "steps": step, "final_loss": history[-1] if history else None,
            "wall_s": time.time() - t0}
