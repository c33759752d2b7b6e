"""Official CroCo checkpoints in, CroCo-DVO training checkpoints in and out.

Official CroCo releases come in three layouts: `croco_kwargs` (v2 releases), `args.model`
holding the constructor call as a string (runs of the official pretraining code), or neither
(v1 `CroCo.pth`, built with the constructor's defaults).
"""
from __future__ import annotations

import ast
from typing import Any, Dict, List, NamedTuple, Tuple

import torch

from .config import DVOConfig, _variant_fields, config_from_dict, config_to_dict
from .model import CroCoDVO, is_backbone_parameter
from .safe_load import load_checkpoint

# CroCoNet's constructor defaults (what v1 checkpoints were built with).
CROCO_DEFAULTS: Dict[str, Any] = dict(
    img_size=224, patch_size=16, mask_ratio=0.9,
    enc_embed_dim=768, enc_depth=12, enc_num_heads=12,
    dec_embed_dim=512, dec_depth=8, dec_num_heads=16,
    mlp_ratio=4.0, norm_im2_in_dec=True, pos_embed="cosine",
)

POS_EMBED_BUFFERS = ("enc_pos_embed", "dec_pos_embed")


# ---- official checkpoint layouts ----------------------------------------------------------
def _kwargs_from_call_string(s: str) -> Dict[str, Any]:
    """"CroCoNet(enc_embed_dim=1024, pos_embed='RoPE100')" -> dict, literals only (no eval)."""
    try:
        call = ast.parse(s.strip(), mode="eval").body
    except SyntaxError as e:
        raise ValueError(f"args.model is not a constructor call: {s!r}") from e
    if not isinstance(call, ast.Call) or call.args:
        raise ValueError(f"args.model must be a call with keyword arguments only: {s!r}")
    out = {}
    for kw in call.keywords:
        if kw.arg is None:
            raise ValueError(f"args.model: **kwargs are not supported: {s!r}")
        try:
            out[kw.arg] = ast.literal_eval(kw.value)
        except ValueError as e:
            raise ValueError(f"args.model: keyword {kw.arg!r} is not a literal: {s!r}") from e
    return out


def _args_model_string(args: Any):
    if isinstance(args, dict):
        return args.get("model")
    return getattr(args, "model", None)


def parse_croco_kwargs(ckpt: Dict[str, Any]) -> Dict[str, Any]:
    """CroCoNet constructor kwargs of an official checkpoint, defaults filled in."""
    kwargs: Dict[str, Any] = {}
    if "croco_kwargs" in ckpt:
        kwargs = dict(ckpt["croco_kwargs"])
    elif "args" in ckpt and _args_model_string(ckpt["args"]) is not None:
        kwargs = _kwargs_from_call_string(str(_args_model_string(ckpt["args"])))
    return {**CROCO_DEFAULTS, **kwargs}


def _backbone_fields(k: Dict[str, Any]) -> Dict[str, Any]:
    if not k.get("norm_im2_in_dec", True):
        raise ValueError("croco_kwargs: norm_im2_in_dec=False (no norm_y in the decoder) is not supported")
    ratio = float(k["mlp_ratio"])
    return dict(
        patch_size=int(k["patch_size"]),
        enc_dim=int(k["enc_embed_dim"]), enc_depth=int(k["enc_depth"]), enc_heads=int(k["enc_num_heads"]),
        enc_mlp_dim=int(k["enc_embed_dim"] * ratio),
        dec_dim=int(k["dec_embed_dim"]), dec_depth=int(k["dec_depth"]), dec_heads=int(k["dec_num_heads"]),
        dec_mlp_dim=int(k["dec_embed_dim"] * ratio),
        pos_embed=str(k["pos_embed"]),
    )


def config_from_croco(croco_kwargs: Dict[str, Any], **dvo_fields) -> DVOConfig:
    """A DVOConfig with the checkpoint's backbone, a variant (default dvo+dpt+ad) and any
    CroCo-DVO field (resolution, heads, ...) from dvo_fields. Backbone fields may be repeated
    in dvo_fields only with the checkpoint's value."""
    backbone = _backbone_fields({**CROCO_DEFAULTS, **croco_kwargs})
    for key, value in dvo_fields.items():
        if key in backbone and value != backbone[key]:
            raise ValueError(f"{key}={value!r} contradicts the checkpoint's {key}={backbone[key]!r}")
    fields = dict(dvo_fields)
    variant = fields.pop("variant", DVOConfig.variant)
    base = DVOConfig(name=fields.pop("name", "crocodvo-custom"), **backbone)
    if fields.get("adapter_dim"):
        base = base.replace(adapter_dim=fields["adapter_dim"])
    cfg = _variant_fields(base, variant).replace(**fields)
    cfg.validate()
    return cfg


# ---- loading the backbone -----------------------------------------------------------------
class LoadReport(NamedTuple):
    loaded: List[str]       # copied from the checkpoint
    recomputed: List[str]   # positional embeddings kept as computed for our grid
    ignored: List[str]      # pretraining-only checkpoint tensors
    missing: List[str]      # ours, absent from the checkpoint (only with strict=False)
    unexpected: List[str]   # checkpoint's, unknown to us (only with strict=False)


def _pretraining_only(name: str) -> bool:
    return name == "mask_token" or name.startswith("prediction_head.")


def _names(names: List[str], limit: int = 8) -> str:
    more = f" (+{len(names) - limit} more)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def _pos_embed_hint(model: CroCoDVO, missing: List[str], unexpected: List[str]) -> str:
    if any(n in POS_EMBED_BUFFERS for n in missing):
        return f" (the checkpoint looks RoPE-based but the config has pos_embed={model.cfg.pos_embed!r})"
    if any(n in POS_EMBED_BUFFERS for n in unexpected):
        return f" (the checkpoint uses cosine embeddings but the config has pos_embed={model.cfg.pos_embed!r})"
    return ""


def load_croco_backbone(model: CroCoDVO, state_dict: Dict[str, torch.Tensor], strict: bool = True) -> LoadReport:
    """Copies an official CroCo encoder/decoder into `model` (heads and adapters untouched).

    Accepts the state dict or the whole checkpoint (its `model` entry). Raises ValueError
    naming the tensors that are mis-shaped, missing or unknown (the last two only if strict).
    """
    if isinstance(state_dict.get("model"), dict):
        state_dict = state_dict["model"]
    ours = {**dict(model.named_parameters()), **dict(model.named_buffers())}
    wanted = {n: t for n, t in model.state_dict().items() if is_backbone_parameter(n)}

    ignored = sorted(n for n in state_dict if _pretraining_only(n))
    missing = [n for n in wanted if n not in state_dict]
    unexpected = [n for n in state_dict if n not in wanted and not _pretraining_only(n)]
    loaded, recomputed, mismatched = [], [], []
    for name in (n for n in wanted if n in state_dict):
        src, dst = state_dict[name], wanted[name]
        if name in POS_EMBED_BUFFERS and src.dim() == 2 and src.shape[1] == dst.shape[1]:
            # Deterministic in the grid: ours is always right for our grid. A stored table of
            # the same shape may still be another grid's (CroCo's are square), so compare.
            same = src.shape == dst.shape and torch.allclose(src.float(), dst, rtol=0, atol=1e-6)
            (loaded if same else recomputed).append(name)
        elif tuple(src.shape) == tuple(dst.shape):
            loaded.append(name)
        else:
            mismatched.append(f"{name} (checkpoint {list(src.shape)}, model {list(dst.shape)})")

    if mismatched:
        raise ValueError(f"CroCo checkpoint has mis-shaped tensors: {_names(mismatched)}")
    if strict and (missing or unexpected):
        parts = ([f"missing {_names(missing)}"] if missing else []) + \
                ([f"unexpected {_names(unexpected)}"] if unexpected else [])
        raise ValueError("CroCo checkpoint does not match the model: " + "; ".join(parts)
                         + _pos_embed_hint(model, missing, unexpected))
    with torch.no_grad():
        for name in loaded:
            ours[name].copy_(state_dict[name])
    return LoadReport(loaded, recomputed, ignored, missing, unexpected)


# ---- training checkpoints -----------------------------------------------------------------
def save_training_checkpoint(path, model: CroCoDVO, cfg: DVOConfig, **extra) -> None:
    """{'model': state_dict, 'dvo_config': config dict, **extra} (e.g. optimizer, epoch)."""
    clash = {"model", "dvo_config"} & set(extra)
    if clash:
        raise ValueError(f"extra entries may not be named {', '.join(sorted(clash))}")
    torch.save({"model": model.state_dict(), "dvo_config": config_to_dict(cfg), **extra}, path)


def load_training_checkpoint(path) -> Tuple[DVOConfig, Dict[str, torch.Tensor], Dict[str, Any]]:
    """Read through crocodvo.safe_load (restricted unpickling: UnsafeCheckpointError for a file
    that names anything but tensors, containers, numbers, strings, argparse.Namespace and numpy
    arrays)."""
    ckpt = load_checkpoint(path)
    if not isinstance(ckpt, dict) or "dvo_config" not in ckpt or "model" not in ckpt:
        raise ValueError(f"{path}: not a CroCo-DVO training checkpoint (needs 'model' and 'dvo_config')")
    return config_from_dict(ckpt["dvo_config"]), ckpt["model"], ckpt


def model_from_training_checkpoint(path) -> CroCoDVO:
    """The model of a training checkpoint, weights loaded strictly, in eval mode."""
    cfg, state, _ = load_training_checkpoint(path)
    model = CroCoDVO(cfg)
    model.load_state_dict(state, strict=True)
    return model.eval()
