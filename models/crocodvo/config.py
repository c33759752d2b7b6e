"""CroCo-DVO hyper-parameters and the named configurations.

One `DVOConfig` describes a model completely; the converter writes it into the .dvo file
(`HyperParams` in runtime/schema/dvo_model.fbs) and the C++ runtime reads it back, so the
field names here, in the schema and in runtime/src/hparams.h are kept the same.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Tuple

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

VARIANTS = ("dvo", "dvo+ad", "dvo+dpt", "dvo+dpt+ad", "dvo-dpt(e)", "dvo+dpt(e)+ad")


@dataclass(frozen=True)
class DVOConfig:
    name: str = "crocodvo-base"
    variant: str = "dvo+dpt+ad"

    img_height: int = 256
    img_width: int = 320
    patch_size: int = 16

    enc_dim: int = 768
    enc_depth: int = 12
    enc_heads: int = 12
    enc_mlp_dim: int = 3072

    dec_dim: int = 512
    dec_depth: int = 8
    dec_heads: int = 16
    dec_mlp_dim: int = 2048

    norm_eps: float = 1e-6

    pos_embed: str = "cosine"  # "cosine" or "RoPE<base>", e.g. "RoPE100"
    rope_f0: float = 1.0

    depth_head: str = "dpt"  # "linear" or "dpt"
    # Indices into [enc block 0..enc_depth-1, dec block 0..dec_depth-1]; the last encoder
    # entry is taken after enc_norm, the last decoder entry after dec_norm.
    dpt_hooks: Tuple[int, ...] = (13, 15, 17, 19)
    dpt_layer_dims: Tuple[int, ...] = (96, 192, 384, 768)
    dpt_feature_dim: int = 256
    dpt_last_dim: int = 32

    adapter_dim: int = 32  # 0 disables the AdaptFormer adapters
    adapter_scale: float = 0.1

    pose_hidden_dim: int = 256
    pose_rot_scale: float = 0.01
    pose_trans_scale: float = 0.01

    depth_activation: str = "sigmoid_disparity"
    min_depth: float = 0.1
    max_depth: float = 100.0

    mean: Tuple[float, float, float] = IMAGENET_MEAN
    std: Tuple[float, float, float] = IMAGENET_STD

    # ---- derived -------------------------------------------------------------------------
    @property
    def grid_h(self) -> int:
        return self.img_height // self.patch_size

    @property
    def grid_w(self) -> int:
        return self.img_width // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid_h * self.grid_w

    @property
    def rope_base(self) -> float:
        """RoPE frequency base parsed from pos_embed ("RoPE100" -> 100); 0 for cosine."""
        if self.pos_embed == "cosine":
            return 0.0
        return float(self.pos_embed[len("RoPE"):])

    def replace(self, **changes) -> "DVOConfig":
        return dataclasses.replace(self, **changes)

    def validate(self) -> None:
        """Raises ValueError naming the first inconsistent field."""
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(f"config {self.name}: {msg}")

        need(self.img_height % self.patch_size == 0 and self.img_width % self.patch_size == 0,
             f"resolution {self.img_width}x{self.img_height} is not a multiple of patch {self.patch_size}")
        need(self.enc_dim % self.enc_heads == 0, "enc_heads does not divide enc_dim")
        need(self.dec_dim % self.dec_heads == 0, "dec_heads does not divide dec_dim")
        need(self.pos_embed == "cosine" or (self.pos_embed.startswith("RoPE") and self.rope_base > 0),
             f"pos_embed must be 'cosine' or 'RoPE<base>', got {self.pos_embed!r}")
        if self.pos_embed == "cosine":
            need(self.enc_dim % 4 == 0 and self.dec_dim % 4 == 0, "cosine embedding needs dims divisible by 4")
        else:
            need((self.enc_dim // self.enc_heads) % 4 == 0 and (self.dec_dim // self.dec_heads) % 4 == 0,
                 "RoPE needs head dims divisible by 4")
        need(self.depth_head in ("linear", "dpt"), f"depth_head must be linear or dpt, got {self.depth_head!r}")
        if self.depth_head == "dpt":
            need(self.patch_size == 16, "the DPT head upsamples by 16: patch_size must be 16")
            need(len(self.dpt_hooks) == 4 and len(self.dpt_layer_dims) == 4, "DPT needs 4 hooks and 4 layer dims")
            n = self.enc_depth + self.dec_depth
            need(all(0 <= h < n for h in self.dpt_hooks), f"DPT hooks must lie in [0, {n})")
        need(self.adapter_dim >= 0, "adapter_dim must be >= 0")
        need(self.depth_activation == "sigmoid_disparity", "depth_activation must be sigmoid_disparity")
        need(0 < self.min_depth < self.max_depth, "need 0 < min_depth < max_depth")


def _variant_fields(cfg: DVOConfig, variant: str) -> DVOConfig:
    """Applies a paper variant to a backbone config (hooks scaled to the config's depths)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    e, d = cfg.enc_depth, cfg.dec_depth
    adapters = cfg.adapter_dim if cfg.adapter_dim else 32
    ad = adapters if variant.endswith("+ad") else 0
    if variant in ("dvo", "dvo+ad"):
        return cfg.replace(variant=variant, depth_head="linear", adapter_dim=ad)
    if "(e)" in variant:
        # DPT(E): encoder blocks at 1/4, 2/4, 3/4, 4/4 of the depth (3, 6, 9, 12 for ViT-B).
        hooks = tuple(e * k // 4 - 1 for k in (1, 2, 3, 4))
    else:
        # Paper default: decoder blocks at 1/4 .. 4/4 of the decoder (2, 4, 6, 8 for 8 blocks).
        hooks = tuple(e + d * k // 4 - 1 for k in (1, 2, 3, 4))
    return cfg.replace(variant=variant, depth_head="dpt", dpt_hooks=hooks, adapter_dim=ad)


_BACKBONES = {
    # The paper's model: ViT-B/16 encoder, 512-wide 8-block decoder (CroCo v1 / v2 small decoder).
    "crocodvo-base": DVOConfig(),
    # CroCo v2 BaseDecoder: 768-wide, 12-block decoder.
    "crocodvo-base-basedec": DVOConfig(name="crocodvo-base-basedec", dec_dim=768, dec_depth=12,
                                       dec_heads=12, dec_mlp_dim=3072),
    # ViT-L encoder (CroCo v2 large), base decoder.
    "crocodvo-large": DVOConfig(name="crocodvo-large", enc_dim=1024, enc_depth=24, enc_heads=16,
                                enc_mlp_dim=4096, dec_dim=768, dec_depth=12, dec_heads=12,
                                dec_mlp_dim=3072),
    # Demo and bench-sized model: runs in milliseconds, a few MB.
    "crocodvo-small": DVOConfig(name="crocodvo-small", img_height=128, img_width=160,
                                enc_dim=48, enc_depth=4, enc_heads=2, enc_mlp_dim=192,
                                dec_dim=48, dec_depth=4, dec_heads=2, dec_mlp_dim=192,
                                dpt_layer_dims=(12, 24, 48, 48), dpt_feature_dim=24, dpt_last_dim=12,
                                adapter_dim=8, pose_hidden_dim=48),
    # Test-sized model: odd 7x5 patch grid and odd-ish widths to exercise every tail.
    "crocodvo-tiny": DVOConfig(name="crocodvo-tiny", img_height=80, img_width=112,
                               enc_dim=24, enc_depth=4, enc_heads=2, enc_mlp_dim=40,
                               dec_dim=24, dec_depth=4, dec_heads=3, dec_mlp_dim=44,
                               dpt_layer_dims=(8, 12, 16, 20), dpt_feature_dim=8, dpt_last_dim=6,
                               adapter_dim=5, pose_hidden_dim=12),
}

CONFIG_NAMES = tuple(_BACKBONES)


def get_config(name: str = "crocodvo-base", variant: str = "dvo+dpt+ad", **overrides) -> DVOConfig:
    """A named backbone with a paper variant applied, then any field overridden."""
    if name not in _BACKBONES:
        raise ValueError(f"unknown config {name!r}; known: {', '.join(CONFIG_NAMES)}")
    base = _BACKBONES[name]
    if "adapter_dim" in overrides and overrides["adapter_dim"]:
        base = base.replace(adapter_dim=overrides["adapter_dim"])
    cfg = _variant_fields(base, variant).replace(**overrides)
    cfg.validate()
    return cfg


def config_to_dict(cfg: DVOConfig) -> dict:
    return dataclasses.asdict(cfg)


def config_from_dict(d: dict) -> DVOConfig:
    known = {f.name for f in dataclasses.fields(DVOConfig)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"unknown config fields: {', '.join(sorted(unknown))}")
    d = dict(d)
    for k in ("dpt_hooks", "dpt_layer_dims", "mean", "std"):
        if k in d:
            d[k] = tuple(d[k])
    cfg = DVOConfig(**d)
    cfg.validate()
    return cfg
