"""dvo_convert: a PyTorch CroCo-DVO checkpoint -> the versioned .dvo model file.

    dvo_convert CHECKPOINT -o OUT.dvo [--precision fp32|fp16|int8] [--height H --width W] [--variant V]
                [--dpt-hooks a,b,c,d] [--name NAME] [--quiet]
                [--stage-precision encoder=int8,dpt=fp16,...] [--layer-precision depth_head.head.4=fp32,...]
                [--int8-convs int8|fp16|fp32] [--auto-precision [--budget ...]] [--pack reference|x86_avx2|x86_vnni|arm_neon|arm_dotprod|arm_i8mm]
                [--calibrate FRAMES_DIR [--calib-frames N] [--calib-percentile P] [--activations static|dynamic]
                 [--report REPORT.json]]
    dvo_convert MODEL.dvo -o OUT.dvo --pack FAMILY     (the same model, every layer weight repacked)
    dvo_convert --inspect FILE.dvo

Precisions (docs/QUANTIZATION.md): fp32 writes format 1.0 files, byte for byte as before. fp16
stores Linear and convolution weights as IEEE half (biases, norms, positional tables and the two
transposed convolutions stay fp32). int8 stores Linear weights (with the patch embedding and the
DPT 1x1 convolutions, which the runtime runs as Linear layers) as symmetric per-output-channel
int8, and 3x3 convolutions of int8 layers as --int8-convs (default int8). --precision int8 makes
the encoder and decoder int8 but for their attention output projections, the pose head fp32 and
the other stages fp16 (INT8_RECIPE, INT8_FP16_LAYERS); with --auto-precision it starts from the
DPT head int8 too (INT8_MEASURED_RECIPE) and moves to fp16 what the measured budget does not
allow. --precision fp16 keeps the pose head fp32 too (FP32_STAGES). Per stage (patch_embed, encoder, decoder (with
decoder_embed), linear_head, dpt, pose) and per layer (module name) overrides refine --precision. Activations of int8 layers are quantised per token at
run time, or with static scales calibrated on frames (--calibrate); the calibration prints a
per-layer error report (and --report writes it as JSON). --pack writes every layer weight in a
kernel family's layout so the runtime uses them in place and repacks nothing at open.

Checkpoint layouts accepted (docs/MODEL_FORMAT.md, "Converting"):
  training   {'model', 'dvo_config'}       written by models/crocodvo/checkpoint.py
  croco_kwargs {'model', 'croco_kwargs'}   CroCo v2 releases
  args       {'model', 'args'}             official pretraining runs (args.model = "CroCoNet(...)")
  v1         {'model'}                     CroCo v1 defaults
  bare       a state dict itself           treated as the v1 ("neither") case
In the official layouts the CroCo-DVO fields (heads, adapters, DPT dims and hooks) are inferred
from the tensors present and from --variant / --dpt-hooks.  The expected tensor names and shapes
are those of crocodvo.model.CroCoDVO(cfg).state_dict(); anything missing, unexpected or
mis-shaped is an error that names the tensor (exit status 2, one line on stderr).

Python: convert(ckpt_obj_or_path, out_path, **options) -> ConvertResult.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple

_HERE = os.path.dirname(os.path.abspath(__file__))
_MODELS = os.path.join(os.path.dirname(_HERE), "models")   # the crocodvo package, as the tests import it
for _p in (_HERE, _MODELS):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import numpy as np  # noqa: E402

import dvo_format  # noqa: E402
import dvo_packing  # noqa: E402
import dvo_quant  # noqa: E402

PRODUCER = dvo_format.DEFAULT_PRODUCER
PRECISIONS = ("fp32", "fp16", "int8")
POS_EMBED_BUFFERS = ("enc_pos_embed", "dec_pos_embed")
STAGES = ("patch_embed", "encoder", "decoder", "linear_head", "dpt", "pose")
# What int8 layers store their 3x3 convolutions as: int8 (per-channel weights, the input quantised
# per tensor at run time), fp16 or fp32 (for a CPU without int8 convolution kernels of its own,
# docs/QUANTIZATION.md).
INT8_CONV_CHOICES = ("int8", "fp16", "fp32")
DEFAULT_INT8_CONVS = "int8"
# --precision int8 quantises the stages where int8 pays and the error budget allows; the others
# default to fp16 (measured per stage on the bundled random models, docs/QUANTIZATION.md: the
# patch embedding, the DPT 1x1 convolutions and the pose head each cost a large share of the
# int8 error budget for a small share of the multiply-adds). --stage-precision overrides.
INT8_RECIPE = {"patch_embed": "fp16", "encoder": "int8", "decoder": "int8", "linear_head": "fp16",
               "dpt": "fp16", "pose": "fp32"}
# --auto-precision measures before it keeps a layer int8, so it starts from the DPT head int8 too
# (most of a DPT model's multiply-adds): on the bundled trained model the whole head int8 stays
# within the budget, on random-weight models it does not (docs/QUANTIZATION.md), and the
# measurement moves back to fp16 what the budget does not allow.
INT8_MEASURED_RECIPE = dict(INT8_RECIPE, dpt="int8")
# Stages that --precision fp16 and int8 keep fp32 (--stage-precision overrides). The pose head's
# first layer subtracts the two frames' tokens (on a trained model its two halves nearly cancel,
# crocodvo.train.difference_pose_head), which amplifies any rounding of its weights: with only
# the pose head fp16 the bundled trained model's pose6 relative L2 is 0.013 against the 1e-3
# budget (docs/QUANTIZATION.md). It is about 5,000 weights.
FP32_STAGES = ("pose",)
# Inside the recipe's int8 stages the attention output projections (attn.proj, cross_attn.proj;
# 1/12 of an encoder block's and 2/16 of a decoder block's Linear multiply-adds) stay fp16. On the
# bundled model their input is >99.9% the same vector for every token (near-uniform attention), so
# a per-token int8 scale fixed by that common part leaves little resolution for the token-varying
# part that carries the depth; with them int8 the runtime misses the depth and translation
# budgets (docs/QUANTIZATION.md, "Choosing the recipe"). Matched on the last two name components.
# Only the recipe applies this: --stage-precision STAGE=int8 makes every Linear of the stage int8.
INT8_FP16_LAYERS = (("attn", "proj"), ("cross_attn", "proj"))


class ConvertError(ValueError):
    """A checkpoint that cannot be converted; the message is one line naming the cause."""


class ConvertResult(NamedTuple):
    path: str
    cfg: Any               # the DVOConfig written into the file (target resolution)
    layout: str            # training | croco_kwargs | args | v1 | bare
    tensors: int
    parameters: int
    file_size: int
    notes: List[str]       # dropped keys, recomputed embeddings, inferred fields
    dtypes: Dict[str, int] = {}           # stored dtype -> number of tensors
    layers: Dict[str, Tuple[str, str, str]] = {}  # weight module -> (kind, stage, stored dtype)
    report: Optional[Dict[str, Any]] = None  # the calibration / quantisation report (--calibrate)
    version: Tuple[int, int] = (1, 0)


# ---- loading and layout detection ---------------------------------------------------------

def _torch():
    import torch
    return torch


def _is_tensor(x) -> bool:
    return isinstance(x, _torch().Tensor)


def _load(src) -> Tuple[Any, str]:
    """(checkpoint object, label for messages and the file's description). Files are read
    through crocodvo.safe_load: a checkpoint that names anything but tensors, containers,
    numbers, strings, argparse.Namespace and numpy arrays is refused (unpickling it could run
    code), a ConvertError naming what it named."""
    if isinstance(src, (str, os.PathLike)):
        path = os.fspath(src)
        if not os.path.isfile(path):
            raise ConvertError(f"{path}: no such checkpoint file")
        from crocodvo.safe_load import UnsafeCheckpointError, load_checkpoint
        try:
            obj = load_checkpoint(path)
        except UnsafeCheckpointError as e:
            raise ConvertError(str(e)) from None
        except Exception as e:  # pickle / zip errors: one line, no traceback
            raise ConvertError(f"{path}: cannot load as a PyTorch checkpoint ({type(e).__name__}: {e})") from None
        return obj, os.path.basename(path)
    return src, "<in-memory checkpoint>"


def detect_layout(obj) -> str:
    if isinstance(obj, Mapping) and "model" in obj:
        if not isinstance(obj["model"], Mapping):
            raise ConvertError(f"checkpoint['model'] is a {type(obj['model']).__name__}, expected a state dict")
        if "dvo_config" in obj:
            return "training"
        if "croco_kwargs" in obj:
            return "croco_kwargs"
        if "args" in obj:
            return "args"
        return "v1"
    if isinstance(obj, Mapping) and obj and all(_is_tensor(v) for v in obj.values()):
        return "bare"
    keys = ", ".join(sorted(map(str, obj))[:8]) if isinstance(obj, Mapping) else type(obj).__name__
    raise ConvertError(f"unrecognised checkpoint: expected a dict with 'model' or a state dict, got {keys}")


def _clean_state_dict(sd: Mapping[str, Any], notes: List[str]) -> Dict[str, Any]:
    """Strips DDP 'module.' prefixes and drops pretraining-only tensors (with a note)."""
    out: Dict[str, Any] = {}
    stripped = 0
    dropped: List[str] = []
    for k, v in sd.items():
        k = str(k)
        name = k
        while name.startswith("module."):
            name = name[len("module."):]
        if name != k:
            stripped += 1
        if name in out:
            raise ConvertError(f"tensor {name!r} appears twice (with and without a 'module.' prefix)")
        if name == "mask_token" or name.startswith("prediction_head."):   # CroCo pretraining only
            dropped.append(name)
            continue
        if not _is_tensor(v):
            raise ConvertError(f"state-dict entry {name!r} is a {type(v).__name__}, not a tensor")
        out[name] = v
    if stripped:
        notes.append(f"stripped the DDP 'module.' prefix from {stripped} names")
    if dropped:
        notes.append(f"dropped {len(dropped)} pretraining-only tensors ({', '.join(_summarise(dropped))})")
    return out


def _summarise(names: Sequence[str], limit: int = 4) -> List[str]:
    names = list(names)
    return names[:limit] + ([f"... {len(names) - limit} more"] if len(names) > limit else [])


# ---- configuration ------------------------------------------------------------------------

def _parse_hooks(hooks) -> Optional[Tuple[int, ...]]:
    if hooks is None:
        return None
    if isinstance(hooks, str):
        try:
            hooks = [int(h) for h in hooks.replace(" ", "").split(",") if h != ""]
        except ValueError:
            raise ConvertError(f"--dpt-hooks {hooks!r}: expected four comma-separated integers") from None
    hooks = tuple(int(h) for h in hooks)
    if len(hooks) != 4:
        raise ConvertError(f"--dpt-hooks: expected 4 hook indices, got {len(hooks)}")
    return hooks


def _variant_structure(variant: str) -> Tuple[str, bool]:
    """(depth head, adapters) a variant name implies."""
    return ("dpt" if "dpt" in variant else "linear"), variant.endswith("+ad")


def _check_variant_matches(variant: str, head: str, adapter_dim: int, where: str) -> None:
    from crocodvo.config import VARIANTS
    if variant not in VARIANTS:
        raise ConvertError(f"--variant {variant!r}: unknown; known: {', '.join(VARIANTS)}")
    want_head, want_ad = _variant_structure(variant)
    if want_head != head:
        have = "a DPT head (depth_head.act_postprocess.*)" if head == "dpt" else "a linear head (depth_head.proj.*)"
        raise ConvertError(f"--variant {variant} needs a {'DPT' if want_head == 'dpt' else 'linear'} depth head, "
                           f"but {where} has {have}")
    if want_ad != (adapter_dim > 0):
        have = f"adapters of width {adapter_dim}" if adapter_dim else "no adapters"
        raise ConvertError(f"--variant {variant} {'needs' if want_ad else 'has no'} adapters, but {where} has {have}")


def infer_dvo_fields(sd: Mapping[str, Any], backbone, variant: Optional[str], notes: List[str]) -> Dict[str, Any]:
    """CroCo-DVO fields of an official-layout checkpoint from its tensors and --variant:
    variant (whose rule gives the DPT hooks), adapter_dim, pose_hidden_dim, DPT dims."""
    has_linear = "depth_head.proj.weight" in sd
    has_dpt = any(k.startswith(("depth_head.act_postprocess.", "depth_head.scratch.", "depth_head.head.")) for k in sd)
    if has_linear and has_dpt:
        raise ConvertError("checkpoint has both a linear (depth_head.proj.*) and a DPT (depth_head.act_postprocess.*) head")
    if not (has_linear or has_dpt):
        if variant is None:
            raise ConvertError("checkpoint has no depth head (no depth_head.* tensors): a CroCo backbone, not a "
                               "CroCo-DVO model; finetune it first (models/crocodvo) or pass --variant to list what is missing")
        head = _variant_structure(variant)[0]
    else:
        head = "dpt" if has_dpt else "linear"

    f: Dict[str, Any] = {}
    ad = sorted(k for k in sd if k.endswith(".adapter.down_proj.weight"))
    f["adapter_dim"] = int(sd[ad[0]].shape[0]) if ad else 0
    if "pose_head.fc1.weight" in sd:
        f["pose_hidden_dim"] = int(sd["pose_head.fc1.weight"].shape[0])
    posts = [sd.get(f"depth_head.act_postprocess.{i}.0.weight") for i in range(4)]
    if head == "dpt":
        if all(d is not None and d.dim() == 4 for d in posts):
            f["dpt_layer_dims"] = tuple(int(d.shape[0]) for d in posts)
        if "depth_head.scratch.layer1_rn.weight" in sd:
            f["dpt_feature_dim"] = int(sd["depth_head.scratch.layer1_rn.weight"].shape[0])
        if "depth_head.head.2.weight" in sd:
            f["dpt_last_dim"] = int(sd["depth_head.head.2.weight"].shape[0])

    if variant is not None:
        _check_variant_matches(variant, head, f["adapter_dim"], "the checkpoint")
        f["variant"] = variant
        return f
    encoder_hooks = False
    if head == "dpt" and all(d is not None and d.dim() == 4 for d in posts):
        # The 1x1 convs' input widths tell encoder from decoder hooks when the widths differ.
        ins = [int(d.shape[1]) for d in posts]
        if backbone.enc_dim != backbone.dec_dim:
            encoder_hooks = all(c == backbone.enc_dim for c in ins)
        else:
            notes.append("DPT hooks cannot be told from the shapes (enc_dim == dec_dim): using the paper's "
                         "decoder hooks; pass --dpt-hooks or --variant otherwise")
    if head == "dpt" and encoder_hooks:
        f["variant"] = "dvo-dpt(e)" if not f["adapter_dim"] else "dvo+dpt(e)+ad"
        notes.append(f"DPT hooks read the encoder (input width {backbone.enc_dim}): variant {f['variant']}")
    else:
        f["variant"] = "dvo" + ("+dpt" if head == "dpt" else "") + ("+ad" if f["adapter_dim"] else "")
    return f


def _config_from_dict(d) -> Any:
    from crocodvo.config import config_from_dict
    if hasattr(d, "validate") and hasattr(d, "replace"):  # a DVOConfig already
        return d
    if not isinstance(d, Mapping):
        raise ConvertError(f"checkpoint['dvo_config'] is a {type(d).__name__}, expected a dict")
    return config_from_dict(dict(d))


def _img_size(kwargs: Mapping[str, Any]) -> Tuple[int, int]:
    """CroCo's img_size (an int or (H, W), timm's to_2tuple) -> (height, width)."""
    s = kwargs.get("img_size", 224)
    if isinstance(s, (int, float)):
        return int(s), int(s)
    s = tuple(int(v) for v in s)
    if len(s) != 2:
        raise ConvertError(f"croco img_size {s!r}: expected an int or (height, width)")
    return s


def _known_name(cfg) -> str:
    """The named configuration whose backbone the checkpoint has, else crocodvo-custom."""
    from crocodvo.config import CONFIG_NAMES, get_config
    keys = ("patch_size", "enc_dim", "enc_depth", "enc_heads", "enc_mlp_dim", "dec_dim", "dec_depth",
            "dec_heads", "dec_mlp_dim")
    for n in CONFIG_NAMES:
        ref = get_config(n, "dvo")
        if all(getattr(ref, k) == getattr(cfg, k) for k in keys):
            return n
    return "crocodvo-custom"


def _replace(cfg, **changes):
    try:
        new = dataclasses.replace(cfg, **changes)
        new.validate()
    except (TypeError, ValueError) as e:
        raise ConvertError(str(e)) from None
    return new


def build_config(obj, layout: str, sd: Mapping[str, Any], *, variant=None, dpt_hooks=None, name=None,
                 notes: List[str]):
    """The DVOConfig of the checkpoint at its own resolution (before --height/--width)."""
    from crocodvo.config import _variant_fields
    hooks = _parse_hooks(dpt_hooks)
    try:
        if layout == "training":
            cfg = _config_from_dict(obj["dvo_config"])
            if variant is not None and variant != cfg.variant:
                _check_variant_matches(variant, cfg.depth_head, cfg.adapter_dim, f"its dvo_config ({cfg.variant})")
                notes.append(f"variant {cfg.variant} -> {variant} (--variant)")
                cfg = _variant_fields(cfg, variant)   # same structure; re-derives the DPT hooks
        else:
            from crocodvo.checkpoint import config_from_croco, parse_croco_kwargs
            kwargs = parse_croco_kwargs(obj if layout != "bare" else {})
            h, w = _img_size(kwargs)
            backbone = config_from_croco(kwargs, variant="dvo", img_height=h, img_width=w)
            fields = infer_dvo_fields(sd, backbone, variant, notes)
            cfg = config_from_croco(kwargs, img_height=h, img_width=w, name=_known_name(backbone), **fields)
        if hooks is not None:
            if cfg.depth_head != "dpt":
                raise ConvertError(f"--dpt-hooks given, but the model ({cfg.variant}) has a linear depth head")
            cfg = _replace(cfg, dpt_hooks=hooks)
        cfg.validate()
    except ConvertError:
        raise
    except (ValueError, TypeError, KeyError) as e:
        raise ConvertError(f"checkpoint configuration: {e}") from None
    if name is not None:
        cfg = _replace(cfg, name=name)
    return cfg


# ---- tensors ------------------------------------------------------------------------------

def expected_model(cfg):
    """CroCoDVO(cfg) for its state-dict names, shapes and module types only.

    Parameters are created on the meta device (torch.empty intercepted), which skips the
    seconds that initialising a ViT-B costs; buffers (the cosine embeddings) are real. Falls
    back to a plain construction if this torch cannot do that.
    """
    torch = _torch()
    from crocodvo.model import CroCoDVO
    try:
        from torch.overrides import TorchFunctionMode

        class _MetaParameters(TorchFunctionMode):
            def __torch_function__(self, func, types, args=(), kwargs=None):
                kwargs = dict(kwargs or {})
                if func is torch.empty and kwargs.get("device") is None:
                    kwargs["device"] = "meta"
                return func(*args, **kwargs)

        with _MetaParameters():
            return CroCoDVO(cfg)
    except Exception:  # pragma: no cover - older/newer torch without the mode API
        return CroCoDVO(cfg)


def stored_layouts(model) -> Dict[str, str]:
    """state-dict weight name -> 'conv' | 'convT' for every Conv2d / ConvTranspose2d weight."""
    nn = _torch().nn
    out = {}
    for mname, m in model.named_modules():
        key = f"{mname}.weight" if mname else "weight"
        if isinstance(m, nn.ConvTranspose2d):
            out[key] = "convT"
        elif isinstance(m, nn.Conv2d):
            out[key] = "conv"
        elif isinstance(m, (nn.Conv1d, nn.Conv3d, nn.ConvTranspose1d, nn.ConvTranspose3d)):
            raise ConvertError(f"{mname}: {type(m).__name__} has no stored layout in format 1.0")
    return out


def to_stored_layout(kind: Optional[str], a: np.ndarray) -> np.ndarray:
    """PyTorch layout -> the .dvo stored layout (docs/MODEL_FORMAT.md, "Stored layouts")."""
    if kind == "conv":    # OIHW -> OHWI
        return np.ascontiguousarray(a.transpose(0, 2, 3, 1))
    if kind == "convT":   # [I, O, kh, kw] -> [kh, kw, O, I]
        return np.ascontiguousarray(a.transpose(2, 3, 1, 0))
    return np.ascontiguousarray(a)


def from_stored_layout(kind: Optional[str], a: np.ndarray) -> np.ndarray:
    """The inverse of to_stored_layout (for tools and tests)."""
    if kind == "conv":    # OHWI -> OIHW
        return np.ascontiguousarray(a.transpose(0, 3, 1, 2))
    if kind == "convT":   # [kh, kw, O, I] -> [I, O, kh, kw]
        return np.ascontiguousarray(a.transpose(3, 2, 0, 1))
    return np.ascontiguousarray(a)


def _shape(t) -> List[int]:
    return [int(s) for s in t.shape]


def check_tensors(sd: Mapping[str, Any], expected: Mapping[str, Any], what: str) -> None:
    """Raises ConvertError naming the first mis-shaped, missing or unexpected tensor (in that
    order: a mis-shaped tensor is the clearest sign of a configuration mismatch)."""
    for k, ref in expected.items():
        if k in sd and _shape(sd[k]) != _shape(ref):
            raise ConvertError(f"tensor {k!r} has shape {_shape(sd[k])} in the checkpoint, {what} expects {_shape(ref)}")
    missing = [k for k in expected if k not in sd]
    unexpected = [k for k in sd if k not in expected]
    if missing:
        k = missing[0]
        more = f" (and {len(missing) - 1} more: {', '.join(_summarise(missing[1:], 3))})" if len(missing) > 1 else ""
        raise ConvertError(f"missing tensor {k!r} {_shape(expected[k])} needed by {what}{more}")
    if unexpected:
        k = unexpected[0]
        more = f" (and {len(unexpected) - 1} more: {', '.join(_summarise(unexpected[1:], 3))})" if len(unexpected) > 1 else ""
        raise ConvertError(f"unexpected tensor {k!r} {_shape(sd[k])}: not part of {what}{more}")
    for k in expected:
        if not sd[k].is_floating_point():
            raise ConvertError(f"tensor {k!r} has dtype {sd[k].dtype}, expected a floating-point tensor")


def _describe_cfg(cfg) -> str:
    return f"{cfg.name} {cfg.variant} ({cfg.pos_embed}, {cfg.depth_head} head, adapters {cfg.adapter_dim})"


# ---- precisions ---------------------------------------------------------------------------

def stage_of(name: str) -> str:
    """The stage a state-dict name (or module name) belongs to."""
    if name.startswith("patch_embed"):
        return "patch_embed"
    if name.startswith(("enc_blocks.", "enc_norm", "enc_pos_embed")):
        return "encoder"
    if name.startswith(("decoder_embed", "dec_blocks.", "dec_norm", "dec_pos_embed")):
        return "decoder"
    if name.startswith("depth_head.proj"):
        return "linear_head"
    if name.startswith("depth_head."):
        return "dpt"
    if name.startswith("pose_head."):
        return "pose"
    raise ConvertError(f"tensor {name!r} belongs to no known stage")


def _parse_assignments(spec, what: str) -> Dict[str, str]:
    if spec is None or spec == "":
        return {}
    if isinstance(spec, Mapping):
        items = [(str(k), str(v)) for k, v in spec.items()]
    else:
        items = []
        for part in str(spec).replace(" ", "").split(","):
            if not part:
                continue
            if "=" not in part:
                raise ConvertError(f"{what} {part!r}: expected NAME=PRECISION")
            k, v = part.split("=", 1)
            items.append((k, v))
    out: Dict[str, str] = {}
    for k, v in items:
        if v not in PRECISIONS:
            raise ConvertError(f"{what} {k}={v}: precision must be one of {', '.join(PRECISIONS)}")
        out[k] = v
    return out


def parse_stage_precision(spec) -> Dict[str, str]:
    """'encoder=int8,dpt=fp16' (or a dict) -> {stage: precision}; unknown stages are an error."""
    out = _parse_assignments(spec, "--stage-precision")
    for k in out:
        if k not in STAGES:
            raise ConvertError(f"--stage-precision {k}: unknown stage; stages: {', '.join(STAGES)}")
    return out


def module_kinds(model) -> Dict[str, str]:
    """Weight-bearing module name -> linear | patch | conv1x1 | conv | convT (norms excluded)."""
    nn = _torch().nn
    out = {}
    for name, m in model.named_modules():
        if isinstance(m, nn.ConvTranspose2d):
            out[name] = "convT"
        elif isinstance(m, nn.Conv2d):
            if name == "patch_embed.proj":
                out[name] = "patch"
            elif tuple(m.kernel_size) == (1, 1) and tuple(m.stride) == (1, 1):
                out[name] = "conv1x1"
            else:
                out[name] = "conv"
        elif isinstance(m, nn.Linear):
            out[name] = "linear"
    return out


def recipe_precision(name: str, stage: str, recipe: Mapping[str, str] = INT8_RECIPE) -> str:
    """What --precision int8 gives a weight module without overrides: the recipe's precision for
    its stage (INT8_RECIPE; INT8_MEASURED_RECIPE with --auto-precision), and fp16 for the
    INT8_FP16_LAYERS of its int8 stages."""
    prec = recipe[stage]
    if prec == "int8" and tuple(name.split(".")[-2:]) in INT8_FP16_LAYERS:
        return "fp16"
    return prec


def _stored_dtype(kind: str, precision: str, int8_convs: str) -> str:
    if precision == "fp32" or kind == "convT":   # transposed convs: tiny, always fp32
        return "F32"
    if precision == "fp16":
        return "F16"
    if kind in ("linear", "patch", "conv1x1"):   # Linear layers to the runtime
        return "I8"
    return {"int8": "I8", "fp16": "F16"}.get(int8_convs, "F32")


def plan_precisions(kinds: Mapping[str, str], precision: str, stage_precision=None, layer_precision=None,
                    int8_convs: str = DEFAULT_INT8_CONVS,
                    recipe: Mapping[str, str] = INT8_RECIPE) -> Dict[str, Tuple[str, str, str, str]]:
    """module -> (kind, stage, requested precision, stored dtype) for every weight module.

    Order of precedence: --layer-precision (a module name, or a prefix of whole name components:
    'enc_blocks.0' covers that block), then --stage-precision, then --precision (int8: INT8_RECIPE
    per stage, with INT8_FP16_LAYERS fp16, recipe_precision).
    """
    if precision not in PRECISIONS:
        raise ConvertError(f"--precision {precision}: expected one of {', '.join(PRECISIONS)}")
    if int8_convs not in INT8_CONV_CHOICES:
        raise ConvertError(f"--int8-convs {int8_convs}: expected one of {', '.join(INT8_CONV_CHOICES)}")
    stages = parse_stage_precision(stage_precision)
    layers = _parse_assignments(layer_precision, "--layer-precision")
    used = {k: False for k in layers}
    plan = {}
    for name, kind in kinds.items():
        stage = stage_of(name)
        default = recipe_precision(name, stage, recipe) if precision == "int8" else precision
        if stage in FP32_STAGES:
            default = "fp32"
        prec = stages.get(stage, default)
        best = None
        for key in layers:
            if name == key or name.startswith(key + "."):
                if best is None or len(key) > len(best):
                    best = key
        if best is not None:
            prec = layers[best]
            used[best] = True
        plan[name] = (kind, stage, prec, _stored_dtype(kind, prec, int8_convs))
    unknown = [k for k, u in used.items() if not u]
    if unknown:
        raise ConvertError(f"--layer-precision {unknown[0]}: no layer of this model is called that "
                           f"(module names as in the state dict, e.g. depth_head.head.4 or enc_blocks.0.mlp.fc1)")
    return plan


def _summary(plan: Mapping[str, Tuple[str, str, str, str]]) -> str:
    """'int8' / 'fp16' / 'fp32' when uniform, else per stage: 'encoder int8, dpt int8+fp16, ...'."""
    req = {p[2] for p in plan.values()}
    if len(req) == 1:
        return req.pop()
    if all(p[2] == recipe_precision(m, p[1]) for m, p in plan.items()):
        return "int8 (encoder, decoder except attention output projections; pose head fp32; fp16 elsewhere)"
    if all(p[2] == ("fp32" if p[1] in FP32_STAGES else "fp16") for p in plan.values()):
        return "fp16 (pose head fp32)"
    parts = []
    for st in STAGES:
        ps = sorted({p[2] for p in plan.values() if p[1] == st})
        if ps:
            parts.append(f"{st} {'+'.join(ps)}")
    return "mixed (" + ", ".join(parts) + ")"


# ---- conversion ---------------------------------------------------------------------------

def convert(ckpt, out_path: str, *, precision: str = "fp32", height: Optional[int] = None,
            width: Optional[int] = None, variant: Optional[str] = None, dpt_hooks=None,
            name: Optional[str] = None, quiet: bool = True, log=None, stage_precision=None,
            layer_precision=None, int8_convs: str = DEFAULT_INT8_CONVS, pack: str = "reference",
            calibrate: Optional[str] = None, calib_frames: int = 24, calib_percentile: float = 99.99,
            activations: Optional[str] = None, report: Optional[str] = None,
            calib_images: Optional[Sequence[Any]] = None, auto_precision: bool = False,
            budget=None) -> ConvertResult:
    """Converts a checkpoint (a path or an already-loaded object) to OUT_PATH.

    Options mirror the CLI flags (calib_images: uint8 [H, W, 3] frames instead of a --calibrate
    folder).  Raises ConvertError (a ValueError) with a one-line message.  With quiet=False the
    summary line goes to `log` (default stdout), notes and the calibration report to stderr.
    """
    if precision not in PRECISIONS:
        raise ConvertError(f"--precision {precision}: expected one of {', '.join(PRECISIONS)}")
    if pack not in dvo_packing.FAMILIES:
        raise ConvertError(f"--pack {pack}: expected one of {', '.join(dvo_packing.FAMILIES)}")
    calibrating = calibrate is not None or calib_images is not None
    if activations is None:
        activations = "static" if calibrating else "dynamic"
    if activations not in ("static", "dynamic"):
        raise ConvertError(f"--activations {activations}: expected static or dynamic")
    if activations == "static" and not calibrating:
        raise ConvertError("--activations static needs calibration frames (--calibrate DIR)")
    if report is not None and not calibrating:
        raise ConvertError("--report needs calibration frames (--calibrate DIR)")
    if auto_precision and not calibrating:
        raise ConvertError("--auto-precision needs calibration frames (--calibrate DIR)")
    budget_d = parse_budget(budget)
    if not (0.0 < float(calib_percentile) <= 100.0):
        raise ConvertError(f"--calib-percentile {calib_percentile}: expected a value in (0, 100]")
    torch = _torch()
    from crocodvo.pos_embed import cosine_pos_embed_2d

    notes: List[str] = []
    obj, label = _load(ckpt)
    layout = detect_layout(obj)
    sd = _clean_state_dict(obj if layout == "bare" else obj["model"], notes)
    cfg = build_config(obj, layout, sd, variant=variant, dpt_hooks=dpt_hooks, name=name, notes=notes)

    model = expected_model(cfg)
    expected = model.state_dict()
    check_tensors(sd, expected, f"{cfg.name} {cfg.variant}")
    kinds = stored_layouts(model)
    plan = plan_precisions(module_kinds(model), precision, stage_precision, layer_precision, int8_convs,
                           INT8_MEASURED_RECIPE if auto_precision else INT8_RECIPE)
    del model
    if calibrating and not any(p[3] in ("I8", "F16") for p in plan.values()):
        notes.append("calibration frames given for an fp32 model: the report compares fp32 with itself")

    if (height is not None or width is not None):
        h = cfg.img_height if height is None else int(height)
        w = cfg.img_width if width is None else int(width)
        if h <= 0 or w <= 0 or h % cfg.patch_size or w % cfg.patch_size:
            raise ConvertError(f"--height/--width {w}x{h}: both must be positive multiples of the patch size "
                               f"{cfg.patch_size}")
        target = _replace(cfg, img_height=h, img_width=w)
    else:
        target = cfg
    regrid = (target.grid_h, target.grid_w) != (cfg.grid_h, cfg.grid_w)

    floats: Dict[str, np.ndarray] = {}
    for k in expected:
        if target.pos_embed == "cosine" and k in POS_EMBED_BUFFERS and regrid:
            dim = target.enc_dim if k == "enc_pos_embed" else target.dec_dim
            a = cosine_pos_embed_2d(dim, target.grid_h, target.grid_w).numpy().astype(np.float32)
        else:
            a = sd[k].detach().to(device="cpu", dtype=torch.float32).contiguous().numpy()
        floats[k] = a
    if target.pos_embed == "cosine":
        if regrid:
            notes.append(f"recomputed enc/dec_pos_embed for the {target.grid_w}x{target.grid_h} patch grid "
                         f"(checkpoint: {cfg.grid_w}x{cfg.grid_h})")

    # Calibration and the error report run the float PyTorch model at the target resolution.
    rep = None
    if calibrating:
        plan, rep = _calibrate(target, floats, plan, calibrate, calib_images, calib_frames, float(calib_percentile),
                               activations == "static", budget_d if auto_precision else None,
                               None if quiet else sys.stderr)
        if auto_precision:
            a = rep["auto_precision"]
            notes.append(f"--auto-precision: {len(a['fp16'])} of the int8 layers moved to fp16 "
                         f"({100 * a['int8_mac_fraction']:.0f}% of the int8 multiply-adds kept); emulated "
                         f"{'within' if a['within_budget'] else 'NOT within'} the budget")
    input_scales = rep["input_scales"] if rep else {}

    tensors: List[Any] = []
    dtypes: Dict[str, int] = {}
    for k in expected:
        a = to_stored_layout(kinds.get(k), floats[k])
        mod = k[:-len(".weight")] if k.endswith(".weight") else None
        dt = plan[mod][3] if mod in plan else "F32"
        dtypes[dt] = dtypes.get(dt, 0) + 1
        # Every layer weight but the transposed convolutions' (read as they are) can be pre-packed.
        packable = pack != "reference" and mod in plan and plan[mod][0] != "convT"
        scales, s_in = None, 0.0
        if dt == "F16":
            try:
                a = dvo_quant.to_fp16(a, k)
            except ValueError as e:
                raise ConvertError(str(e)) from None
        elif dt == "I8":
            q, scales = dvo_quant.quantize_weight_rows(a.reshape(a.shape[0], -1))
            a = q.reshape(a.shape)
            s_in = float(input_scales.get(mod, 0.0))
        packed = dvo_packing.pack_tensor(pack, k, a, scales) if packable else None
        if packed is not None:
            tensors.append(dvo_format.TensorData(k, packed, shape=a.shape, dtype=dt, packing=pack, scale=scales,
                                                 axis=0, input_scale=s_in))
        elif dt == "F32":
            tensors.append((k, a))
        elif dt == "F16":
            tensors.append(dvo_format.TensorData(k, a))
        else:
            tensors.append(dvo_format.TensorData(k, a, scale=scales, axis=0, input_scale=s_in))
    if any(p[2] == "int8" and p[0] == "conv" for p in plan.values()) and int8_convs != "int8":
        notes.append(f"int8: 3x3 convolutions stored {int8_convs} (--int8-convs)")
    if pack != "reference":
        kept = [m for m, p in plan.items() if p[0] == "conv" and p[3] != "F32" and
                dvo_packing.conv_packed_bytes(pack, p[3], 1, 3, 1) == 0]
        notes.append(f"--pack {pack}: every layer weight pre-packed (transposed convolutions are read as they are)"
                     + (f"; {len(kept)} convolutions stay plain: {pack} reads them in the reference layout, in place"
                        if kept else ""))

    summary = _summary(plan)
    act = "" if "I8" not in dtypes else (", static activation scales" if activations == "static" else
                                           ", dynamic activations")
    desc = (f"converted from {label} ({layout} layout) at {target.img_width}x{target.img_height}, {summary}{act}"
            + (f", packed for {pack}" if pack != "reference" else "") + "; "
            f"stored layouts: Linear [out,in], Conv2d OHWI, ConvTranspose2d [kh,kw,O,I]")
    info = dvo_format.write_dvo(out_path, target, tensors, name=target.name, variant=target.variant,
                                producer=PRODUCER, description=desc)
    params = int(sum(a.size for a in floats.values()))
    res = ConvertResult(out_path, target, layout, info["tensors"], params, info["file_size"], notes, dtypes,
                        {m: (p[0], p[1], p[3]) for m, p in plan.items()}, rep, (1, info["version_minor"]))
    if rep is not None and report:
        import json
        with open(report, "w") as f:
            json.dump(rep, f, indent=1)
    if not quiet:
        for n in notes:
            print(f"dvo_convert: note: {n}", file=sys.stderr)
        if rep is not None:
            print(dvo_quant.format_report(rep), file=sys.stderr)
        print(f"dvo_convert: wrote {out_path}: {res.tensors} tensors, {params} parameters, {res.file_size} bytes; "
              f"{_describe_cfg(target)}, {target.img_width}x{target.img_height}, {summary}{act}; from {label} ({layout})",
              file=log or sys.stdout)
    return res


def parse_budget(spec) -> Dict[str, float]:
    """'absrel=0.01,rot=0.05,trans=1' (or a dict) -> the int8 budget of docs/QUANTIZATION.md."""
    out = {"depth_absrel": 0.01, "rotation_deg": 0.05, "translation_dir_deg": 1.0}
    alias = {"absrel": "depth_absrel", "rot": "rotation_deg", "trans": "translation_dir_deg"}
    if spec is None or spec == "":
        return out
    items = spec.items() if isinstance(spec, Mapping) else (p.split("=", 1) for p in str(spec).replace(" ", "").split(",") if p)
    for k, v in items:
        key = alias.get(k, k)
        if key not in out:
            raise ConvertError(f"--budget {k}: expected absrel, rot or trans")
        try:
            out[key] = float(v)
        except ValueError:
            raise ConvertError(f"--budget {k}={v}: not a number") from None
    return out


def _calibrate(target, floats: Mapping[str, np.ndarray], plan, folder, images, limit: int, percentile: float,
               static: bool, budget: Optional[Dict[str, float]], log) -> Tuple[Dict[str, Any], Dict[str, Any]]:
    """(the plan, after --auto-precision's changes; the calibration report)."""
    torch = _torch()
    from crocodvo.model import CroCoDVO
    if images is None:
        try:
            frames, _ = dvo_quant.load_frames(folder, limit)
        except ValueError as e:
            raise ConvertError(str(e)) from None
    else:
        frames = [np.ascontiguousarray(f, dtype=np.uint8) for f in images][:limit if limit > 0 else None]
        if not frames:
            raise ConvertError("calibration: no frames given")
    model = CroCoDVO(target).eval()
    model.load_state_dict({k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in floats.items()}, strict=True)
    layers = {m: (p[0], "int8" if p[3] == "I8" else "fp16", p[1]) for m, p in plan.items() if p[3] in ("I8", "F16")}
    rep = dvo_quant.calibrate_and_report(model, target, frames, layers, percentile, static)
    if budget is None:
        return plan, rep
    auto = dvo_quant.auto_precision(model, target, frames, layers, rep["input_scales"], budget, log)
    plan = dict(plan)
    for m in auto["fp16"]:
        kind, stage, _, _ = plan[m]
        plan[m] = (kind, stage, "fp16", "F16")
    layers = {m: (p[0], "int8" if p[3] == "I8" else "fp16", p[1]) for m, p in plan.items() if p[3] in ("I8", "F16")}
    rep = dvo_quant.calibrate_and_report(model, target, frames, layers, percentile, static)
    rep["auto_precision"] = {k: v for k, v in auto.items() if k != "end_to_end"} | {"budget": budget}
    return plan, rep


# ---- CLI ----------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's own usage dump is noise here)
        self.exit(2, f"dvo_convert: error: {message} (see --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="dvo_convert", description="Convert a PyTorch CroCo-DVO checkpoint to a .dvo model file.",
                epilog="Layouts: training {'model','dvo_config'}, {'model','croco_kwargs'}, {'model','args'}, "
                       "{'model'} (CroCo v1 defaults), or a bare state dict. See docs/MODEL_FORMAT.md.")
    p.add_argument("checkpoint", nargs="?", help="PyTorch checkpoint (.pth)")
    p.add_argument("-o", "--output", help="output .dvo file")
    p.add_argument("--precision", default="fp32", help="fp32 (default), fp16 or int8 (docs/QUANTIZATION.md)")
    p.add_argument("--stage-precision", metavar="STAGE=P,...",
                   help=f"per-stage precision overrides; stages: {', '.join(STAGES)}")
    p.add_argument("--layer-precision", metavar="MODULE=P,...",
                   help="per-layer overrides by module name or name prefix, e.g. depth_head.head.4=fp32")
    p.add_argument("--int8-convs", default=DEFAULT_INT8_CONVS, choices=INT8_CONV_CHOICES,
                   help=f"what int8 stages store 3x3 convolutions as (default {DEFAULT_INT8_CONVS})")
    p.add_argument("--pack", default="reference", choices=dvo_packing.FAMILIES,
                   help="store every layer weight in this kernel family's layout, read in place by its "
                        "runtime (default reference)")
    p.add_argument("--calibrate", metavar="FRAMES_DIR",
                   help="PNG/JPG frames of a video: static activation scales + per-layer error report")
    p.add_argument("--calib-frames", type=int, default=24, help="frames used for calibration (default 24; 0: all)")
    p.add_argument("--calib-percentile", type=float, default=99.99,
                   help="input_scale = this percentile of |x| / 127 (default 99.99; 100 = max)")
    p.add_argument("--activations", choices=("static", "dynamic"),
                   help="int8 activation scales: static (default with --calibrate) or dynamic per token")
    p.add_argument("--report", metavar="REPORT.json", help="write the calibration report as JSON")
    p.add_argument("--auto-precision", action="store_true",
                   help="move the int8 layers that hurt most (per multiply-add) to fp16 until the emulated "
                        "end-to-end error on the calibration frames meets --budget")
    p.add_argument("--budget", metavar="absrel=A,rot=R,trans=T",
                   help="--auto-precision's target: depth AbsRel, rotation and translation-direction differences "
                        "in degrees (default absrel=0.01,rot=0.05,trans=1)")
    p.add_argument("--height", type=int, help="target image height (multiple of the patch); default: the checkpoint's")
    p.add_argument("--width", type=int, help="target image width (multiple of the patch); default: the checkpoint's")
    p.add_argument("--variant", help="variant name (dvo, dvo+ad, dvo+dpt, dvo+dpt+ad, dvo-dpt(e), dvo+dpt(e)+ad); "
                                     "official layouts: also selects the DPT hooks")
    p.add_argument("--dpt-hooks", help="four DPT hook indices a,b,c,d into [enc blocks, dec blocks]")
    p.add_argument("--name", help="model name stored in the file (default: the config's)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--inspect", metavar="FILE.dvo", help="print a .dvo file's preamble, hparams and tensor table, "
                                                         "and which layers this machine repacks at open")
    return p


def repack(in_path: str, out_path: str, pack: str = "reference", quiet: bool = True, log=None) -> Dict[str, int]:
    """Writes the .dvo IN_PATH again with every layer weight in `pack`'s layout ("reference": all
    plain): the same tensors, dtypes, quantisation tables, hyper-parameters and strings, so a model
    whose checkpoint is not at hand can be pre-packed for the robot's kernel family (or unpacked).
    Packing and unpacking move bytes only: the runtime computes the same bits from either file."""
    if pack not in dvo_packing.FAMILIES:
        raise ConvertError(f"--pack {pack}: expected one of {', '.join(dvo_packing.FAMILIES)}")
    d = dvo_format.read_dvo(in_path)
    tensors: List[Any] = []
    for t in d.meta["table"]:
        name, a, q = t["name"], d.tensors[t["name"]], t["quant"]
        if t["packing"] != "reference":
            a, _ = dvo_packing.unpack_tensor(t["packing"], t["dtype"], name, t["shape"], a)
        if q is not None and q["axis"] != 0 and dvo_packing.layer_kind(name, t["shape"]):
            raise ConvertError(f"{in_path}: tensor {name!r} is quantised along axis {q['axis']}; layer weights are "
                               f"per output channel (axis 0)")
        extra = {} if q is None else {"scale": q["scale"], "axis": q["axis"], "input_scale": q["input_scale"]}
        packed = None
        if pack != "reference" and dvo_packing.layer_kind(name, t["shape"]) is not None:
            packed = dvo_packing.pack_tensor(pack, name, a, extra.get("scale"))
        if packed is not None:
            tensors.append(dvo_format.TensorData(name, packed, shape=tuple(t["shape"]), dtype=t["dtype"],
                                                 packing=pack, **extra))
        else:
            tensors.append(dvo_format.TensorData(name, np.array(a), **extra))
    desc = re.sub(r", packed for [a-z0-9_]+", "", d.meta["description"])
    if pack != "reference":
        desc = (desc.replace("; stored layouts", f", packed for {pack}; stored layouts", 1)
                if "; stored layouts" in desc else f"{desc}, packed for {pack}")
    info = dvo_format.write_dvo(out_path, d.config_dict(), tensors, name=d.meta["name"], variant=d.meta["variant"],
                                producer=d.meta["producer"], description=desc)
    if not quiet:
        print(f"dvo_convert: wrote {out_path}: {info['tensors']} tensors, {info['file_size']} bytes; "
              + (f"every layer weight packed for {pack}" if pack != "reference" else "every tensor plain")
              + f" (from {os.path.basename(in_path)})", file=log or sys.stdout)
    return info


# The options that shape a conversion from a checkpoint; a .dvo input takes only --pack.
_CHECKPOINT_ONLY = ("precision", "stage_precision", "layer_precision", "int8_convs", "calibrate", "calib_frames",
                    "calib_percentile", "activations", "report", "auto_precision", "budget", "height", "width",
                    "variant", "dpt_hooks", "name")


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.inspect:
            if args.checkpoint:
                raise ConvertError("--inspect takes a .dvo file and no checkpoint")
            print(dvo_format.describe(args.inspect))
            return 0
        if not args.checkpoint:
            raise ConvertError("no checkpoint given (usage: dvo_convert CHECKPOINT -o OUT.dvo)")
        if not args.output:
            raise ConvertError("no output file given (-o OUT.dvo)")
        if args.checkpoint.endswith(".dvo"):
            defaults = _parser().parse_args([args.checkpoint])
            given = [k for k in _CHECKPOINT_ONLY if getattr(args, k) != getattr(defaults, k)]
            if given:
                raise ConvertError(f"a .dvo input is only repacked (--pack); --{given[0].replace('_', '-')} needs "
                                   f"the checkpoint")
            repack(args.checkpoint, args.output, args.pack, quiet=args.quiet)
            return 0
        convert(args.checkpoint, args.output, precision=args.precision, height=args.height, width=args.width,
                variant=args.variant, dpt_hooks=args.dpt_hooks, name=args.name, quiet=args.quiet,
                stage_precision=args.stage_precision, layer_precision=args.layer_precision,
                int8_convs=args.int8_convs, pack=args.pack, calibrate=args.calibrate, calib_frames=args.calib_frames,
                calib_percentile=args.calib_percentile, activations=args.activations, report=args.report,
                auto_precision=args.auto_precision, budget=args.budget)
    except BrokenPipeError:  # `dvo_convert --inspect F | head`: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (ConvertError, ValueError, OSError) as e:
        msg = " ".join(str(e).split())
        print(f"dvo_convert: error: {msg}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
