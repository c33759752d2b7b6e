"""CroCo-DVO: a CroCo ViT encoder/decoder with a depth head and a pose head.

Per frame pair (cur, prev): both frames are encoded by the shared encoder; the decoder reads
cur and cross-attends to prev; the depth head turns decoder (or encoder) features of cur into
a depth map; the pose head turns the two frames' encoder tokens into T_prev_cur. Because the
encoder depends on one frame only, a stream encodes every frame once (see stream.py), which
is what the C++ runtime does too.
"""
from __future__ import annotations

import math
from typing import Iterator, List, NamedTuple, Optional, Tuple

import torch
from torch import nn

from .config import DVOConfig
from .dpt import DPTHead, LinearDepthHead, logits_to_depth
from .geometry import pose6_to_matrix
from .layers import DecoderBlock, EncoderBlock
from .pos_embed import RoPE2D, cosine_pos_embed_2d, patch_positions


class DVOOutput(NamedTuple):
    depth: torch.Tensor   # [B, 1, H, W], metres up to the unknown monocular scale
    pose6: torch.Tensor   # [B, 6] axis-angle rotation (rad) | translation
    pose: torch.Tensor    # [B, 4, 4] T_prev_cur: X_prev = R X_cur + t
    logits: torch.Tensor  # [B, 1, H, W] depth-head output before the activation


class PatchEmbed(nn.Module):
    def __init__(self, patch: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch, stride=patch)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        """[B, 3, H, W] -> row-major tokens [B, N, dim]."""
        return self.proj(img).flatten(2).transpose(1, 2)


class PoseHead(nn.Module):
    """Per patch MLP on concat(prev, cur) encoder tokens, averaged over patches -> raw [B, 6]."""

    def __init__(self, enc_dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(2 * enc_dim, hidden)
        self.fc2 = nn.Linear(hidden, 6)

    def forward(self, enc_prev: torch.Tensor, enc_cur: torch.Tensor) -> torch.Tensor:
        x = torch.cat([enc_prev, enc_cur], dim=-1)
        return self.fc2(torch.relu(self.fc1(x))).mean(dim=1)


class CroCoDVO(nn.Module):
    def __init__(self, cfg: DVOConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.cosine = cfg.pos_embed == "cosine"
        rope = None if self.cosine else RoPE2D(cfg.rope_base, cfg.rope_f0)

        self.patch_embed = PatchEmbed(cfg.patch_size, cfg.enc_dim)
        if self.cosine:  # persistent, as in CroCo checkpoints
            self.register_buffer("enc_pos_embed", cosine_pos_embed_2d(cfg.enc_dim, cfg.grid_h, cfg.grid_w))
            self.register_buffer("dec_pos_embed", cosine_pos_embed_2d(cfg.dec_dim, cfg.grid_h, cfg.grid_w))
        self.register_buffer("positions", patch_positions(cfg.grid_h, cfg.grid_w), persistent=False)

        ad = dict(adapter_dim=cfg.adapter_dim, adapter_scale=cfg.adapter_scale)
        self.enc_blocks = nn.ModuleList(
            EncoderBlock(cfg.enc_dim, cfg.enc_heads, cfg.enc_mlp_dim, cfg.norm_eps, rope, **ad)
            for _ in range(cfg.enc_depth))
        self.enc_norm = nn.LayerNorm(cfg.enc_dim, eps=cfg.norm_eps)
        self.decoder_embed = nn.Linear(cfg.enc_dim, cfg.dec_dim)
        self.dec_blocks = nn.ModuleList(
            DecoderBlock(cfg.dec_dim, cfg.dec_heads, cfg.dec_mlp_dim, cfg.norm_eps, rope, **ad)
            for _ in range(cfg.dec_depth))
        self.dec_norm = nn.LayerNorm(cfg.dec_dim, eps=cfg.norm_eps)

        self.depth_head = _make_depth_head(cfg)
        self.pose_head = PoseHead(cfg.enc_dim, cfg.pose_hidden_dim)
        self.register_buffer("pose_scale", torch.tensor([cfg.pose_rot_scale] * 3 + [cfg.pose_trans_scale] * 3),
                             persistent=False)
        _init_weights(self)

    # ---- stages ---------------------------------------------------------------------------
    @property
    def needs_decoder(self) -> bool:
        """False for DPT(E): no output depends on the decoder, so it is not run."""
        cfg = self.cfg
        return cfg.depth_head == "linear" or max(cfg.dpt_hooks) >= cfg.enc_depth

    def encode(self, img: torch.Tensor) -> Tuple[torch.Tensor, List[torch.Tensor]]:
        """img [B,3,H,W] normalised -> (tokens after enc_norm, every block's output)."""
        self._check_input(img)
        x = self.patch_embed(img)
        if self.cosine:
            x = x + self.enc_pos_embed
        hooks = []
        for blk in self.enc_blocks:
            x = blk(x, self.positions)
            hooks.append(x)
        x = self.enc_norm(x)
        hooks[-1] = x
        return x, hooks

    def decode(self, enc_cur: torch.Tensor, enc_prev: torch.Tensor) -> Tuple[torch.Tensor, List[torch.Tensor]]:
        """cur tokens cross-attending to prev -> (tokens after dec_norm, every block's output)."""
        x, y = self.decoder_embed(enc_cur), self.decoder_embed(enc_prev)
        if self.cosine:
            x, y = x + self.dec_pos_embed, y + self.dec_pos_embed
        hooks = []
        for blk in self.dec_blocks:
            x, y = blk(x, y, self.positions, self.positions)
            hooks.append(x)
        x = self.dec_norm(x)
        hooks[-1] = x
        return x, hooks

    def depth_logits(self, enc_hooks: List[torch.Tensor], dec_hooks: List[torch.Tensor]) -> torch.Tensor:
        cfg = self.cfg
        if cfg.depth_head == "linear":
            return self.depth_head(dec_hooks[-1], cfg.grid_h, cfg.grid_w)
        feats = list(enc_hooks) + list(dec_hooks)
        return self.depth_head([feats[i] for i in cfg.dpt_hooks], cfg.grid_h, cfg.grid_w)

    def pose6(self, enc_cur: torch.Tensor, enc_prev: torch.Tensor) -> torch.Tensor:
        """[B, 6] = (rot_scale * raw[0:3], trans_scale * raw[3:6]) for T_prev_cur."""
        return self.pose_head(enc_prev, enc_cur) * self.pose_scale

    def forward_tokens(self, enc_cur: torch.Tensor, enc_hooks_cur: List[torch.Tensor],
                       enc_prev: torch.Tensor) -> DVOOutput:
        """Everything after the two encoder passes (what a stream runs per new frame)."""
        dec_hooks = self.decode(enc_cur, enc_prev)[1] if self.needs_decoder else []
        logits = self.depth_logits(enc_hooks_cur, dec_hooks)
        depth = logits_to_depth(logits, self.cfg.min_depth, self.cfg.max_depth)
        pose6 = self.pose6(enc_cur, enc_prev)
        return DVOOutput(depth, pose6, pose6_to_matrix(pose6), logits)

    def forward(self, cur: torch.Tensor, prev: torch.Tensor) -> DVOOutput:
        enc_cur, hooks_cur = self.encode(cur)
        enc_prev, _ = self.encode(prev)
        return self.forward_tokens(enc_cur, hooks_cur, enc_prev)

    def _check_input(self, img: torch.Tensor) -> None:
        want = (3, self.cfg.img_height, self.cfg.img_width)
        if img.dim() != 4 or tuple(img.shape[1:]) != want:
            raise ValueError(f"{self.cfg.name}: expected images [B, {want[0]}, {want[1]}, {want[2]}], "
                             f"got {list(img.shape)} (resize with preprocess.images_to_tensor)")


def _make_depth_head(cfg: DVOConfig) -> nn.Module:
    if cfg.depth_head == "linear":
        return LinearDepthHead(cfg.dec_dim, cfg.patch_size)
    hook_dims = [cfg.enc_dim if h < cfg.enc_depth else cfg.dec_dim for h in cfg.dpt_hooks]
    return DPTHead(hook_dims, cfg.dpt_layer_dims, cfg.dpt_feature_dim, cfg.dpt_last_dim)


# ---- initialisation -----------------------------------------------------------------------
def _init_weights(model: CroCoDVO) -> None:
    """CroCo's init (xavier Linear, zero bias, unit LayerNorm) and AdaptFormer's adapters
    (up_proj zero, so a fresh adapter leaves the pretrained backbone's function unchanged)."""
    for m in model.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    w = model.patch_embed.proj.weight
    nn.init.xavier_uniform_(w.view(w.shape[0], -1))
    for name, m in model.named_modules():
        if name.endswith(".adapter"):
            nn.init.kaiming_uniform_(m.down_proj.weight, a=math.sqrt(5))
            nn.init.zeros_(m.up_proj.weight)
            nn.init.zeros_(m.up_proj.bias)


def _fan_in(m: nn.Module) -> float:
    w = m.weight
    if isinstance(m, nn.ConvTranspose2d):
        # Each output pixel receives in_channels * (k/s)^2 products.
        kh, kw = m.kernel_size
        sh, sw = m.stride
        return w.shape[0] * max(1.0, kh * kw / (sh * sw))
    return float(w[0].numel())


def randomize_for_tests(model: CroCoDVO, seed: int = 0) -> CroCoDVO:
    """Deterministic non-trivial weights for golden parity tests (every tensor matters).

    LayerNorm weight 1 + 0.2 N(0,1); every bias 0.1 N(0,1); Linear/Conv weights
    N(0,1)/sqrt(fan_in), adapters' up_proj included. Tensors are drawn in named_modules()
    order from one CPU torch.Generator, so the result depends on the seed and config only.
    Positional-embedding buffers are deterministic already and are left untouched.
    Finally the depth head's last layer is adjusted on a random probe pair so that the logits
    span about [-3, 3] (the sigmoid's live range) around 0: its weight is scaled by a power of
    two (exact in floating point) and a multiple of 1/64 is taken off its bias, so rounding
    noise in the probe cannot change the result.
    """
    g = torch.Generator().manual_seed(seed)

    def randn(shape) -> torch.Tensor:
        return torch.randn(shape, generator=g, dtype=torch.float32)

    with torch.no_grad():
        for _, m in model.named_modules():
            if isinstance(m, nn.LayerNorm):
                m.weight.copy_(1.0 + 0.2 * randn(m.weight.shape))
                m.bias.copy_(0.1 * randn(m.bias.shape))
            elif isinstance(m, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
                m.weight.copy_(randn(m.weight.shape) / math.sqrt(_fan_in(m)))
                if m.bias is not None:
                    m.bias.copy_(0.1 * randn(m.bias.shape))
        _fit_logit_range(model, randn((2, 3, model.cfg.img_height, model.cfg.img_width)))
    return model


def _fit_logit_range(model: CroCoDVO, probe: torch.Tensor) -> None:
    last = _last_depth_layer(model)
    bias = last.bias.clone()
    last.bias.zero_()  # z = the weight's part of the logits, which the gain scales
    probe = probe.to(bias.device)
    z = model(probe[:1], probe[1:]).logits
    centre = z.median()
    gain = 2.0 ** round(math.log2(3.0 / (z - centre).abs().max().item()))
    last.weight.mul_(gain)
    last.bias.copy_(bias - torch.round((bias.mean() + gain * centre) * 64.0) / 64.0)


def _last_depth_layer(model: CroCoDVO) -> nn.Module:
    head = model.depth_head
    return head.proj if isinstance(head, LinearDepthHead) else head.head[4]


# ---- training helpers ---------------------------------------------------------------------
def is_backbone_parameter(name: str) -> bool:
    """True for the CroCo backbone's own tensors (what an official checkpoint provides)."""
    return not (name.startswith(("depth_head.", "pose_head.")) or ".adapter." in name)


def trainable_parameters(model: CroCoDVO, variant: Optional[str] = None) -> Iterator[Tuple[str, nn.Parameter]]:
    """(name, parameter) that a variant trains: "+ad" variants train adapters and heads only."""
    variant = variant or model.cfg.variant
    for name, p in model.named_parameters():
        if not variant.endswith("+ad") or not is_backbone_parameter(name):
            yield name, p


def freeze_backbone_for_adapters(model: CroCoDVO) -> List[str]:
    """Sets requires_grad so only adapters and heads train; returns the trainable names."""
    keep = {n for n, _ in trainable_parameters(model, variant="+ad")}
    for name, p in model.named_parameters():
        p.requires_grad_(name in keep)
    return sorted(keep)
