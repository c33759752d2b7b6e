"""Self-supervised CroCo-DVO finetuning (the paper's Section 3.2 and 4): the trainer.

    from crocodvo.train import make_train_config, Trainer
    tcfg = make_train_config("tum", data_root="/data/tum", out_dir="runs/tum")
    Trainer(tcfg).train()

or `scripts/train.py --preset tum --data-root /data/tum --out runs/tum` (single process), or
`torchrun --nproc_per_node 8 scripts/train.py ...` (DistributedDataParallel: NCCL on GPUs, gloo
on CPUs; every rank reads the same dataset through a DistributedSampler).

One step: a batch of pairs (cur, prev) -> the shared encoder on both frames -> the model's
output for (cur, prev) (depth of cur, T_prev_cur) and for (prev, cur) (depth of prev,
T_cur_prev) -> losses.pair_loss (both warping directions) -> AdamW.

Presets are the paper's recipes (AdamW; lr 1e-4, 1e-5 on KITTI; NYUv2/TUM/Bonn 50 epochs with
batch 12/8/8; KITTI/Gibson/DDAD 25 epochs with batch 4; 320x256, 832x256 on KITTI, 640x384 on
DDAD; depth caps 10 m indoors, 80 m KITTI, 200 m DDAD) plus `synthetic-small`, the CPU recipe
of the bundled model (docs/TRAINING.md). `batch_size` is the global batch: each of the
world_size ranks takes batch_size / world_size pairs per step.

Outputs in out_dir: checkpoint.pth (the training layout the converter reads: 'model',
'dvo_config', plus optimizer, step, RNG states and the train config for resuming),
metrics.jsonl (one JSON object per line: {"type": "train", ...} every log_every steps,
{"type": "eval", ...} per evaluation), train_config.json.
"""
from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import math
import os
import random
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from .augment import mirror_draw, mirror_pairs
from .checkpoint import (config_from_croco, load_croco_backbone, load_training_checkpoint,
                         parse_croco_kwargs, save_training_checkpoint)
from .config import DVOConfig, get_config
from .dpt import DPTHead
from .geometry import pose6_to_matrix
from .losses import LossWeights, gaussian_blur, model_pair_loss, pair_loss
from .errors import TrainingWarning
from .model import CroCoDVO, freeze_backbone_for_adapters, is_backbone_parameter
from .safe_load import load_checkpoint

# ---- recipes ----------------------------------------------------------------------------------


@dataclass
class TrainConfig:
    preset: str = "custom"
    # data
    dataset: str = "tum"                  # data.DATASET_KINDS
    data_root: Optional[str] = None
    split_file: Optional[str] = None      # KITTI Eigen split (frames used as `cur`)
    sequences: Optional[List[str]] = None  # folder names to use under data_root (None = all)
    intrinsics: Optional[List[float]] = None  # fx fy cx cy at the native resolution (override)
    strides: List[int] = field(default_factory=lambda: [1])
    resize_frames: bool = False           # frames of several sizes in a sequence: resize each (its own
                                          # intrinsics scaled) instead of refusing them (data/common.py)
    cache_frames: bool = False
    num_workers: int = 0
    # held-out evaluation (a sequence with depth and/or ground-truth poses)
    eval_root: Optional[str] = None
    eval_dataset: Optional[str] = None    # defaults to `dataset`
    eval_sequences: Optional[List[str]] = None
    eval_max_frames: Optional[int] = None
    eval_stride: int = 1
    eval_max_depth: Optional[float] = None  # ground-truth cap (defaults to max_depth)
    # model
    model_config: str = "crocodvo-base"
    variant: str = "dvo+dpt+ad"
    img_width: int = 320
    img_height: int = 256
    min_depth: float = 0.1
    max_depth: float = 10.0
    model_overrides: Dict[str, Any] = field(default_factory=dict)
    croco_checkpoint: Optional[str] = None   # official CroCo weights for the backbone
    init_checkpoint: Optional[str] = None    # a CroCo-DVO training checkpoint to start from
    freeze_backbone: Optional[bool] = None   # None: frozen exactly for the "+ad" variants
    depth_init: Optional[float] = None       # initial depth [m] set through the last depth bias
    pose_init: str = "default"               # "zero": pose_head.fc2 zeroed, the first poses are I;
                                             # "difference": also fc1 on enc_prev - enc_cur (difference_pose_head)
    # optimisation
    epochs: int = 50
    max_steps: Optional[int] = None        # overrides epochs when set
    batch_size: int = 8                    # global
    lr: float = 1e-4
    weight_decay: float = 0.01             # on weight matrices / kernels only
    betas: Tuple[float, float] = (0.9, 0.999)
    pose_head_lr_mult: float = 1.0        # the pose head's lr = lr * this (its last layer starts at 0)
    lr_schedule: str = "constant"          # constant | cosine
    warmup_steps: int = 0
    min_lr_ratio: float = 0.1              # cosine floor, as a fraction of lr
    grad_clip: Optional[float] = None
    # loss
    ssim_weight: float = 0.85
    geometry_weight: float = 0.5
    smoothness_weight: float = 0.1
    smooth_power: int = 2
    detach_mask: bool = False
    # coarse to fine (not in the paper; 0 = off): the loss sees both images blurred by a Gaussian
    # of photo_blur_sigma pixels (at the training resolution), the sigma falling linearly to 0
    # over photo_blur_steps steps (0: constant)
    photo_blur_sigma: float = 0.0
    photo_blur_steps: int = 0
    # pose bootstrap (not in the paper; crocodvo.align): a file from scripts/align_pairs.py. For
    # the first pose_prior_steps steps (None: all) the loss warps with the prior's pose, not the
    # network's, and pose_prior_weight * pose_prior_loss pulls the network's pose onto it.
    pose_prior: Optional[str] = None
    pose_prior_steps: Optional[int] = None
    pose_prior_weight: float = 0.1
    # Online E-step (not in the paper; docs/TRAINING.md): from this step on, each pair's prior pose
    # is refined by photometric Gauss-Newton on the network's current depth (crocodvo.pose_refine,
    # the runtime's pose_refine), keeping the prior's translation length. None: the prior as it is.
    pose_refine_start: Optional[int] = None
    # False: the network's pose is computed from detached encoder tokens, so the pose regression
    # (and, once the prior ends, the photometric loss through the pose) trains the pose head only
    # and the encoder learns from the depth alone. Measured on the CPU recipe (docs/TRAINING.md,
    # "The pose prior's translation"): a little better depth, and the head alone does not learn
    # the translation either way; the bundled recipe (scripts/make_trained_model.sh) sets it False
    # with the online E-step.
    pose_grad_to_encoder: bool = True
    # Weight averaging (not in the paper): an exponential moving average of the weights, updated
    # after every step with decay min(ema_decay, (1 + step) / (10 + step)). The average is what
    # the evaluations measure and what the checkpoint's 'model' holds (so the converter and the
    # evaluation scripts read it); the trained weights go to 'train_weights' for resuming.
    # None: off (the checkpoint's 'model' is the trained weights). Measured on the CPU recipe
    # (docs/TRAINING.md, "What we tried"): no gain, so the recipe leaves it off.
    ema_decay: Optional[float] = None
    # Mirror augmentation (not in the paper; crocodvo.augment): each training pair is mirrored
    # left-right with this probability, its intrinsics and prior pose with it, so the loss stays
    # exact. 0: off.
    mirror_prob: float = 0.0
    # bookkeeping
    seed: int = 0
    out_dir: str = "runs/crocodvo"
    log_every: int = 10
    eval_every: Optional[int] = None       # steps; None = at the end only
    ckpt_every: Optional[int] = 500        # steps; always at the end
    resume: Optional[str] = None           # a checkpoint path, or "auto" (out_dir/checkpoint.pth if present)
    # The learning-rate schedule of a resumed run: "original" keeps the checkpoint's schedule
    # length (a larger max_steps then continues at the schedule's end value, the cosine's
    # floor); "stretch" lays the schedule over the new max_steps (the lr jumps back up).
    resume_schedule: str = "original"
    # No-motion check (not in the paper): without a pose prior, the photometric loss of the
    # first motion_check_steps steps is compared with the identity warp's on the same batches
    # (losses.pair_loss with T = I); a mean ratio of at least motion_check_ratio over the
    # window's second half warns (TrainingWarning) that the pose learns no motion. 0: off.
    motion_check_steps: int = 200
    motion_check_ratio: float = 0.8
    threads: Optional[int] = None          # torch.set_num_threads on CPU

    def loss_weights(self) -> LossWeights:
        return LossWeights(self.ssim_weight, self.geometry_weight, self.smoothness_weight,
                           self.smooth_power, self.detach_mask)

    def to_dict(self) -> Dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: Dict[str, Any]) -> "TrainConfig":
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown train config fields: {', '.join(sorted(unknown))}")
        d = dict(d)
        if "betas" in d:
            d["betas"] = tuple(d["betas"])
        return TrainConfig(**d)


_PAPER = dict(model_config="crocodvo-base", variant="dvo+dpt+ad", min_depth=0.1, lr_schedule="constant")

PRESETS: Dict[str, Dict[str, Any]] = {
    "nyuv2": dict(_PAPER, dataset="nyuv2", img_width=320, img_height=256, epochs=50, batch_size=12, lr=1e-4,
                  max_depth=10.0),
    "tum": dict(_PAPER, dataset="tum", img_width=320, img_height=256, epochs=50, batch_size=8, lr=1e-4,
                max_depth=10.0),
    "bonn": dict(_PAPER, dataset="bonn", img_width=320, img_height=256, epochs=50, batch_size=8, lr=1e-4,
                 max_depth=10.0),
    "kitti": dict(_PAPER, dataset="kitti", img_width=832, img_height=256, epochs=25, batch_size=4, lr=1e-5,
                  max_depth=80.0),
    "gibson": dict(_PAPER, dataset="folder", img_width=320, img_height=256, epochs=25, batch_size=4, lr=1e-4,
                   max_depth=10.0),
    "ddad": dict(_PAPER, dataset="folder", img_width=640, img_height=384, epochs=25, batch_size=4, lr=1e-4,
                 max_depth=200.0),
    # The bundled model's CPU recipe (docs/TRAINING.md): crocodvo-small, all weights trained
    # (there is no pretrained small CroCo to freeze), frame strides 1-4 for parallax.
    # With a pose prior (scripts/align_pairs.py, --pose-prior): its translations are at the
    # alignment's constant depth of 3 m, hence depth_init; the pose head starts on the token
    # difference, with raw outputs in radians and metres (scales 1) and a 10x learning rate.
    # The bundled model's chain (scripts/make_trained_model.sh) runs it with --max-steps 2000,
    # pose_refine_start=250 and pose_grad_to_encoder=false.
    "synthetic-small": dict(dataset="synthetic", model_config="crocodvo-small", variant="dvo+dpt+ad",
                            img_width=160, img_height=128, min_depth=0.1, max_depth=10.0,
                            model_overrides={"pose_rot_scale": 1.0, "pose_trans_scale": 1.0},
                            freeze_backbone=False, pose_init="difference", depth_init=3.0,
                            pose_head_lr_mult=10.0, epochs=1000, max_steps=4000, batch_size=4, lr=3e-4,
                            lr_schedule="cosine", warmup_steps=100, grad_clip=1.0,
                            strides=[1, 2, 3, 4], cache_frames=True, log_every=20, eval_every=500,
                            ckpt_every=250, threads=1, eval_max_frames=90),
}
# A custom sequence (a folder of frames with intrinsics.txt, docs/TRAINING.md) at the small
# size: the CPU recipe's model and optimisation on `folder` data. Every weight trains (no
# pretrained small CroCo exists to freeze); like synthetic-small it needs a pose prior
# (scripts/align_pairs.py --dataset folder) to learn motion. No fixed thread count.
PRESETS["folder"] = dict(PRESETS["synthetic-small"], dataset="folder", threads=None)
PRESET_NAMES = tuple(PRESETS)


def make_train_config(preset: str = "custom", **overrides) -> TrainConfig:
    """A preset's recipe with any TrainConfig field overridden (None values are ignored)."""
    if preset != "custom" and preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PRESET_NAMES)}")
    fields = dict(PRESETS.get(preset, {}))
    fields.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig.from_dict(dict(fields, preset=preset))


# ---- distributed ------------------------------------------------------------------------------
@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(backend: Optional[str] = None) -> DistInfo:
    """From torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT); a single
    process when WORLD_SIZE is unset or 1. NCCL when CUDA is available, else gloo."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    cuda = torch.cuda.is_available()
    local = int(os.environ.get("LOCAL_RANK", "0"))
    device = torch.device("cuda", local) if cuda else torch.device("cpu")
    if cuda:
        torch.cuda.set_device(device)
    if world <= 1:
        return DistInfo(0, 1, 0, device)
    if not dist.is_initialized():
        dist.init_process_group(backend or ("nccl" if cuda else "gloo"))
    return DistInfo(dist.get_rank(), dist.get_world_size(), local, device)


class PairForward(nn.Module):
    """One DDP forward per step: both frames encoded once, the model's output for (cur, prev)
    and for (prev, cur). detach_pose_tokens: the poses read detached tokens
    (TrainConfig.pose_grad_to_encoder False)."""

    def __init__(self, model: CroCoDVO, detach_pose_tokens: bool = False):
        super().__init__()
        self.model = model
        self.detach_pose_tokens = detach_pose_tokens

    def forward(self, cur: torch.Tensor, prev: torch.Tensor):
        m = self.model
        enc_c, hooks_c = m.encode(cur)
        enc_p, hooks_p = m.encode(prev)
        out_c, out_p = m.forward_tokens(enc_c, hooks_c, enc_p), m.forward_tokens(enc_p, hooks_p, enc_c)
        if self.detach_pose_tokens:
            out_c, out_p = self._detached_pose(out_c, enc_c, enc_p), self._detached_pose(out_p, enc_p, enc_c)
        return out_c, out_p

    def _detached_pose(self, out, enc_cur, enc_prev):
        pose6 = self.model.pose6(enc_cur.detach(), enc_prev.detach())
        return out._replace(pose6=pose6, pose=pose6_to_matrix(pose6))


class _SkipSampler(torch.utils.data.Sampler):
    """The first `skip` indices of a sampler's epoch dropped (resuming mid-epoch)."""

    def __init__(self, base, skip: int):
        self.base, self.skip = base, skip

    def __iter__(self):
        return itertools.islice(iter(self.base), self.skip, None)

    def __len__(self):
        return max(0, len(self.base) - self.skip)


# ---- model set-up -----------------------------------------------------------------------------
# DVOConfig fields of the CroCo-DVO heads (not in a CroCo checkpoint).
HEAD_FIELDS = ("dpt_layer_dims", "dpt_feature_dim", "dpt_last_dim", "adapter_dim", "pose_hidden_dim")


def build_model_config(tcfg: TrainConfig, croco_ckpt: Optional[dict] = None) -> DVOConfig:
    fields = dict(img_height=tcfg.img_height, img_width=tcfg.img_width, min_depth=tcfg.min_depth,
                  max_depth=tcfg.max_depth, **tcfg.model_overrides)
    if croco_ckpt is not None:
        # The backbone comes from the checkpoint; the heads' sizes from the named config (a CroCo
        # file knows nothing of them), so crocodvo-small from a small CroCo stays crocodvo-small.
        named = get_config(tcfg.model_config, tcfg.variant)
        heads = {k: getattr(named, k) for k in HEAD_FIELDS}
        return config_from_croco(parse_croco_kwargs(croco_ckpt), variant=tcfg.variant,
                                 name=fields.pop("name", f"{tcfg.model_config}-from-croco"), **{**heads, **fields})
    return get_config(tcfg.model_config, tcfg.variant, **fields)


def set_initial_depth(model: CroCoDVO, depth: float) -> None:
    """Shifts the last depth layer's bias so that a zero pre-bias output maps to `depth`."""
    cfg = model.cfg
    lo, hi = 1.0 / cfg.max_depth, 1.0 / cfg.min_depth
    s = min(max((1.0 / depth - lo) / (hi - lo), 1e-4), 1 - 1e-4)
    head = model.depth_head
    last = head.head[4] if isinstance(head, DPTHead) else head.proj
    with torch.no_grad():
        last.bias.fill_(math.log(s / (1 - s)))


def zero_pose_head(model: CroCoDVO) -> None:
    """pose_head.fc2 = 0: every initial pose is exactly the identity (the zero-motion warp),
    instead of a random small motion that the photometric loss must first undo. fc1 still
    gets gradient once fc2 moves off zero (as with AdaptFormer's zero up_proj)."""
    with torch.no_grad():
        model.pose_head.fc2.weight.zero_()
        model.pose_head.fc2.bias.zero_()


def difference_pose_head(model: CroCoDVO) -> None:
    """pose_head.fc1 made to see enc_prev - enc_cur (hidden units in pairs of opposite sign, so
    the pair passes the difference through the ReLU unchanged), fc2 = 0.

    Why: at the start the two frames' tokens are nearly alike, so a random fc1 gives nearly the
    same output for (cur, prev) and (prev, cur) while the two directions' motions are opposite;
    the pose that fits both is zero motion, and the gradient towards telling them apart is
    second order. On the difference the two directions start opposite. Only the initial values
    change: the head is the same layer pair (the runtime does not know)."""
    head = model.pose_head
    dim, hidden = head.fc1.in_features // 2, head.fc1.out_features
    half = hidden // 2
    with torch.no_grad():
        w = head.fc1.weight
        w[:, dim:] = -w[:, :dim]
        w[half:2 * half] = -w[:half]
        head.fc1.bias.zero_()
        head.fc2.weight.zero_()
        head.fc2.bias.zero_()


def build_model(tcfg: TrainConfig, log=print) -> Tuple[CroCoDVO, DVOConfig]:
    croco = None
    if tcfg.croco_checkpoint:
        croco = load_checkpoint(tcfg.croco_checkpoint)  # restricted unpickling (crocodvo.safe_load)
    if tcfg.init_checkpoint:
        cfg, state, _ = load_training_checkpoint(tcfg.init_checkpoint)
        model = CroCoDVO(cfg)
        model.load_state_dict(state, strict=True)
        log(f"initialised from CroCo-DVO checkpoint {tcfg.init_checkpoint}")
    else:
        cfg = build_model_config(tcfg, croco)
        model = CroCoDVO(cfg)
        if croco is not None:
            rep = load_croco_backbone(model, croco)
            log(f"CroCo backbone from {tcfg.croco_checkpoint}: {len(rep.loaded)} tensors loaded, "
                f"{len(rep.recomputed)} recomputed, {len(rep.ignored)} pretraining-only ignored")
        if tcfg.depth_init:
            set_initial_depth(model, tcfg.depth_init)
        if tcfg.pose_init == "zero":
            zero_pose_head(model)
        elif tcfg.pose_init == "difference":
            difference_pose_head(model)
        elif tcfg.pose_init != "default":
            raise ValueError(f"pose_init must be 'default', 'zero' or 'difference', got {tcfg.pose_init!r}")
    freeze = tcfg.freeze_backbone if tcfg.freeze_backbone is not None else cfg.variant.endswith("+ad")
    if freeze:
        freeze_backbone_for_adapters(model)
    return model, cfg


def _param_groups(model: nn.Module, weight_decay: float, pose_head_lr_mult: float = 1.0):
    """Weight decay on matrices and kernels only; the pose head's learning rate times its
    multiplier ('lr_mult', applied by Trainer.train_step)."""
    groups: Dict[Tuple[bool, bool], List[nn.Parameter]] = {}
    for name, p in model.named_parameters():
        if p.requires_grad:
            groups.setdefault((p.dim() >= 2, name.startswith("pose_head.")), []).append(p)
    return [{"params": ps, "weight_decay": weight_decay if decays else 0.0,
             "lr_mult": pose_head_lr_mult if pose else 1.0}
            for (decays, pose), ps in sorted(groups.items())]


def lr_at(tcfg: TrainConfig, step: int, total: int) -> float:
    """The learning rate at `step` of a schedule `total` steps long: linear warm-up over
    warmup_steps, then constant or a cosine from lr down to min_lr_ratio * lr at `total`
    (and that floor after it)."""
    if tcfg.warmup_steps and step < tcfg.warmup_steps:
        return tcfg.lr * (step + 1) / tcfg.warmup_steps
    if tcfg.lr_schedule == "constant":
        return tcfg.lr
    if tcfg.lr_schedule == "cosine":
        span = max(1, total - tcfg.warmup_steps)
        p = min(1.0, (step - tcfg.warmup_steps) / span)
        return tcfg.lr * (tcfg.min_lr_ratio + (1 - tcfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * p)))
    raise ValueError(f"unknown lr_schedule {tcfg.lr_schedule!r}")


def blur_sigma_at(tcfg: TrainConfig, step: int) -> float:
    """The photometric blur at `step`: photo_blur_sigma falling linearly to 0 over photo_blur_steps."""
    if tcfg.photo_blur_sigma <= 0:
        return 0.0
    if tcfg.photo_blur_steps <= 0:
        return tcfg.photo_blur_sigma
    return tcfg.photo_blur_sigma * max(0.0, 1.0 - step / tcfg.photo_blur_steps)


def _rng_state() -> Dict[str, Any]:
    st = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def _set_rng_state(st: Dict[str, Any]) -> None:
    torch.set_rng_state(st["torch"])
    np.random.set_state(st["numpy"])
    random.setstate(st["python"])
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


# ---- the trainer ------------------------------------------------------------------------------
class Trainer:
    """Builds model, data, optimizer from a TrainConfig; `train()` runs to max_steps/epochs.

    model / train_set / eval_data may be passed in (tests); otherwise they come from the config.
    eval_data: (frames uint8 list, gt depths list or None, gt poses [N,4,4] or None).
    """

    def __init__(self, tcfg: TrainConfig, model: Optional[CroCoDVO] = None,
                 train_set: Optional[torch.utils.data.Dataset] = None, eval_data=None,
                 dist_info: Optional[DistInfo] = None, quiet: bool = False):
        self.tcfg = tcfg
        self.quiet = quiet
        self.dist = dist_info or init_distributed()
        if tcfg.threads and self.dist.device.type == "cpu":
            torch.set_num_threads(int(tcfg.threads))
        seed_everything(tcfg.seed)
        built = model is None
        if model is None:
            model, cfg = build_model(tcfg, log=self.log)
        else:
            cfg = model.cfg
        self.cfg = cfg
        self.model = model.to(self.dist.device)
        self.trainable = [n for n, p in self.model.named_parameters() if p.requires_grad]
        groups = _param_groups(self.model, tcfg.weight_decay, tcfg.pose_head_lr_mult)
        self.optimizer = torch.optim.AdamW(groups, lr=tcfg.lr, betas=tuple(tcfg.betas))
        self.pair = PairForward(self.model, detach_pose_tokens=not tcfg.pose_grad_to_encoder)
        if tcfg.ema_decay is not None and not 0.0 < tcfg.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in (0, 1), got {tcfg.ema_decay}")
        self.ema_model = copy.deepcopy(self.model).eval() if tcfg.ema_decay is not None else None
        if self.ema_model is not None:
            self.ema_model.requires_grad_(False)
        # (average, trained) tensor pairs, bound once: state_dict() tensors share the modules'
        # storage, and load_state_dict copies into it, so the pairs stay valid across a resume.
        trained = self.model.state_dict()
        self._ema_pairs = [] if self.ema_model is None else [
            (avg, trained[name]) for name, avg in self.ema_model.state_dict().items()]
        if self.dist.distributed:
            # DPT(E) leaves the decoder without gradient: DDP must be told.
            unused = not self.model.needs_decoder and any(n.startswith("dec") for n in self.trainable)
            ids = [self.dist.device.index] if self.dist.device.type == "cuda" else None
            self.pair = nn.parallel.DistributedDataParallel(self.pair, device_ids=ids,
                                                            find_unused_parameters=unused)
        self.train_set = train_set if train_set is not None else self._build_train_set()
        self.eval_data = eval_data if eval_data is not None else self._build_eval_data()
        if tcfg.batch_size % self.dist.world_size:
            raise ValueError(f"batch_size {tcfg.batch_size} is not divisible by world_size {self.dist.world_size}")
        self.local_batch = tcfg.batch_size // self.dist.world_size
        self.sampler = torch.utils.data.DistributedSampler(
            self.train_set, num_replicas=self.dist.world_size, rank=self.dist.rank, shuffle=True,
            seed=tcfg.seed, drop_last=True)
        self.steps_per_epoch = len(self.sampler) // self.local_batch
        if self.steps_per_epoch == 0:
            raise ValueError(f"{len(self.train_set)} pairs are fewer than one batch per rank "
                             f"({self.local_batch}, world size {self.dist.world_size})")
        self.total_steps = tcfg.max_steps or tcfg.epochs * self.steps_per_epoch
        # The learning-rate schedule's length: total_steps, or on resume the checkpoint's
        # (resume_schedule "original"); saved in the checkpoint as 'schedule_steps'.
        self.schedule_steps = self.total_steps
        if tcfg.resume_schedule not in ("original", "stretch"):
            raise ValueError(f"resume_schedule must be 'original' or 'stretch', got {tcfg.resume_schedule!r}")
        self.step = 0
        self.weights = tcfg.loss_weights()
        self.pose_prior = None
        if not 0.0 <= tcfg.mirror_prob <= 1.0:
            raise ValueError(f"mirror_prob {tcfg.mirror_prob} is not a probability in [0, 1]")
        if tcfg.pose_refine_start is not None and not tcfg.pose_prior:
            raise ValueError("pose_refine_start refines the pose prior's poses: it needs pose_prior")
        if tcfg.pose_prior:
            from .align import PosePrior
            self.pose_prior = PosePrior.load(tcfg.pose_prior)
            self._sequence_names = [s.name for s in self.train_set.sequences]
            self.log(f"pose prior {tcfg.pose_prior}: {len(self.pose_prior.steps)} consecutive poses "
                     f"(depth {self.pose_prior.depth} m), used for "
                     f"{tcfg.pose_prior_steps if tcfg.pose_prior_steps is not None else 'all'} steps")
        self.history: List[Dict[str, Any]] = []
        self._motion_window: List[Tuple[float, float, float, float]] = []
        self.motion_check_ratio: Optional[float] = None  # the no-motion check's measured ratio
        self._motion_start = 0
        if tcfg.resume:
            path = os.path.join(tcfg.out_dir, "checkpoint.pth") if tcfg.resume == "auto" else tcfg.resume
            if os.path.isfile(path):
                self.load(path)
                self._motion_start = self.step
            elif tcfg.resume != "auto":
                raise FileNotFoundError(f"resume: {path} does not exist")
        if built:  # once everything given has been read and checked
            self._warn_frozen_random_backbone()

    # ---- logging ----
    def log(self, msg: str) -> None:
        if not self.quiet and (not hasattr(self, "dist") or self.dist.is_main):
            print(msg, flush=True)

    def warn(self, msg: str) -> None:
        """A TrainingWarning (rank 0 only): shown on stderr even with quiet."""
        if self.dist.is_main:
            warnings.warn(msg, TrainingWarning, stacklevel=3)

    def _warn_frozen_random_backbone(self) -> None:
        """A "+ad" variant (or freeze_backbone) freezes the CroCo backbone; with no CroCo
        checkpoint (or CroCo-DVO checkpoint) loaded that backbone is its random initialisation."""
        t = self.tcfg
        frozen = [n for n, p in self.model.named_parameters() if not p.requires_grad and is_backbone_parameter(n)]
        if not frozen or t.croco_checkpoint or t.init_checkpoint:
            return
        n_train = sum(p.numel() for p in self.model.parameters() if p.requires_grad)
        n_all = sum(p.numel() for p in self.model.parameters())
        why = "freeze_backbone" if t.freeze_backbone else f"variant {self.cfg.variant}"
        self.warn(f"{why} freezes the backbone, but no CroCo checkpoint is loaded: the frozen backbone is "
                  f"random, so only {n_train:,} of {n_all:,} parameters train (adapters and heads). Pass "
                  "--croco-checkpoint FILE, or --full-finetune to train every weight.")

    def _write_metrics(self, rec: Dict[str, Any]) -> None:
        self.history.append(rec)
        if not self.dist.is_main:
            return
        os.makedirs(self.tcfg.out_dir, exist_ok=True)
        with open(os.path.join(self.tcfg.out_dir, "metrics.jsonl"), "a") as f:
            f.write(json.dumps(rec) + "\n")

    # ---- data ----
    def _build_train_set(self):
        from .data import PairDataset, load_sequences
        t = self.tcfg
        if not t.data_root:
            raise ValueError("data_root is required (or pass train_set)")
        seqs = load_sequences(t.dataset, t.data_root, t.split_file, t.intrinsics, t.sequences, t.resize_frames)
        ds = PairDataset(seqs, t.img_width, t.img_height, t.strides, cache=t.cache_frames)
        self.log(f"train data: {len(seqs)} sequences, {sum(len(s) for s in seqs)} frames, {len(ds)} pairs "
                 f"(strides {list(t.strides)})")
        return ds

    def _build_eval_data(self):
        from .data import load_sequences
        from .eval_metrics import load_eval_sequence
        t = self.tcfg
        if not t.eval_root:
            return None
        seqs = load_sequences(t.eval_dataset or t.dataset, t.eval_root, None, t.intrinsics, t.eval_sequences,
                              t.resize_frames)
        return load_eval_sequence(seqs[0], t.eval_max_frames, t.eval_stride)

    # ---- checkpoints ----
    def save(self, path: Optional[str] = None) -> Optional[str]:
        if not self.dist.is_main:
            return None
        path = path or os.path.join(self.tcfg.out_dir, "checkpoint.pth")
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        tmp = path + ".tmp"
        extra = {} if self.ema_model is None else {"train_weights": self.model.state_dict()}
        save_training_checkpoint(tmp, self.deployed_model, self.cfg, optimizer=self.optimizer.state_dict(),
                                 step=self.step, epoch=self.step // self.steps_per_epoch,
                                 rng=_rng_state(), train_config=self.tcfg.to_dict(),
                                 trainable=self.trainable, schedule_steps=int(self.schedule_steps), **extra)
        os.replace(tmp, path)
        return path

    def load(self, path: str) -> None:
        cfg, state, ckpt = load_training_checkpoint(path)
        if cfg != self.cfg:
            raise ValueError(f"{path}: its dvo_config differs from this run's model config")
        if self.ema_model is not None:
            if "train_weights" not in ckpt:
                raise ValueError(f"{path}: saved without ema_decay, so it has no trained weights beside "
                                 "an average; resume it without ema_decay")
            self.ema_model.load_state_dict(state, strict=True)
            state = ckpt["train_weights"]
        self.model.load_state_dict(state, strict=True)
        if "optimizer" in ckpt:
            self.optimizer.load_state_dict(ckpt["optimizer"])
        self.step = int(ckpt.get("step", 0))
        if "rng" in ckpt:
            _set_rng_state(ckpt["rng"])
        self.log(f"resumed from {path} at step {self.step}")
        self._resume_schedule(path, ckpt)

    def _resume_schedule(self, path: str, ckpt: Dict[str, Any]) -> None:
        """The schedule length of a resumed run (TrainConfig.resume_schedule), said in the log."""
        t = self.tcfg
        original = ckpt.get("schedule_steps")
        if original is None:  # written before the schedule length was saved: its config's
            old = ckpt.get("train_config") or {}
            original = old.get("max_steps") or int(old.get("epochs", t.epochs)) * self.steps_per_epoch
        original = int(original)
        if t.resume_schedule == "original":
            self.schedule_steps = original
        if original == self.total_steps or t.lr_schedule == "constant" and not t.warmup_steps:
            return
        lr_orig = lr_at(t, self.step, original)
        lr_new = lr_at(t, self.step, self.total_steps)
        if t.resume_schedule == "original":
            tail = (f"; steps {original}-{self.total_steps} run at its end value {lr_at(t, original, original):.3g}"
                    if self.total_steps > original else "")
            self.log(f"lr schedule: the original {original} steps kept (lr {lr_orig:.3g} at step {self.step}{tail}); "
                     f"--resume-schedule stretch lays it over {self.total_steps} steps (lr {lr_new:.3g})")
        else:
            self.log(f"lr schedule: stretched from {original} to {self.total_steps} steps (lr at step {self.step}: "
                     f"{lr_orig:.3g} -> {lr_new:.3g}); --resume-schedule original keeps it")

    # ---- one step ----
    def train_step(self, batch: Dict[str, torch.Tensor]) -> Dict[str, float]:
        dev = self.dist.device
        cur, prev, K = batch["cur"].to(dev), batch["prev"].to(dev), batch["K"].to(dev)
        mean = torch.tensor(self.cfg.mean, device=dev).view(1, 3, 1, 1)
        std = torch.tensor(self.cfg.std, device=dev).view(1, 3, 1, 1)
        lr = lr_at(self.tcfg, self.step, self.schedule_steps)
        for g in self.optimizer.param_groups:
            g["lr"] = lr * g.get("lr_mult", 1.0)
        prior = self._prior_poses(batch)
        if self.tcfg.mirror_prob > 0:
            which = mirror_draw(self.tcfg.mirror_prob, cur.shape[0], self.tcfg.seed, self.step, self.dist.rank)
            cur, prev, K, prior = mirror_pairs(which, cur, prev, K, prior)
        self.pair.train()
        out_cur, out_prev = self.pair((cur - mean) / std, (prev - mean) / std)
        sigma = blur_sigma_at(self.tcfg, self.step)
        img_cur, img_prev = gaussian_blur(cur, sigma), gaussian_blur(prev, sigma)
        if prior is not None and self.tcfg.pose_refine_start is not None and self.step >= self.tcfg.pose_refine_start:
            from .pose_refine import refine_prior_poses
            prior = refine_prior_poses(cur, prev, out_cur.depth, K, prior)
        if prior is None:
            terms = model_pair_loss(out_cur, out_prev, img_cur, img_prev, K, self.weights)
        else:
            from .align import pose_prior_loss
            terms = pair_loss(img_cur, img_prev, out_cur.depth, out_prev.depth, prior, torch.linalg.inv(prior), K,
                              self.weights)
            reg = pose_prior_loss(out_cur.pose6, out_prev.pose6, prior, self.pose_prior)
            terms["loss"] = terms["loss"] + self.tcfg.pose_prior_weight * reg
            terms["pose_prior"] = reg.detach()
        if prior is None and self._motion_check_on():
            with torch.no_grad():  # the identity warp's error on the same batch (no RNG, no gradient)
                eye = torch.eye(4, device=dev).expand(cur.shape[0], 4, 4)
                ident = pair_loss(img_cur, img_prev, out_cur.depth.detach(), out_prev.depth.detach(), eye, eye, K,
                                  self.weights)
            terms["photometric_identity"] = ident["photometric_unmasked"]
        self.optimizer.zero_grad(set_to_none=True)
        terms["loss"].backward()
        if self.tcfg.grad_clip:
            torch.nn.utils.clip_grad_norm_([p for p in self.model.parameters() if p.requires_grad],
                                           self.tcfg.grad_clip)
        self.optimizer.step()
        self._update_ema()
        self.step += 1
        stats = {k: float(v.detach()) for k, v in terms.items()}
        with torch.no_grad():
            stats["depth_median"] = float(out_cur.depth.median())
            stats["trans_norm"] = float(out_cur.pose6[:, 3:].norm(dim=1).mean())
            stats["rot_deg"] = float(out_cur.pose6[:, :3].norm(dim=1).mean() * 180.0 / math.pi)
        stats["lr"] = lr
        stats["blur_sigma"] = sigma
        if "photometric_identity" in stats:
            self._motion_check(stats)
        return stats

    # ---- the no-motion check ----
    def _motion_check_on(self) -> bool:
        n = self.tcfg.motion_check_steps
        return bool(n) and n > 0 and self.pose_prior is None and self.step < n and self._motion_start < n

    def _motion_check(self, stats: Dict[str, float]) -> None:
        """Collects (photometric, identity) over the window; at its end, warns when the second
        half's mean ratio is at least motion_check_ratio (TrainConfig)."""
        t, step = self.tcfg, self.step - 1  # the step just taken
        n = t.motion_check_steps
        if step >= n // 2:
            self._motion_window.append((stats["photometric_unmasked"], stats["photometric_identity"],
                                        stats["trans_norm"], stats["rot_deg"]))
        if self.step != n or not self._motion_window:
            return
        w = np.array(self._motion_window, dtype=np.float64)
        ratio = float(w[:, 0].mean() / max(w[:, 1].mean(), 1e-12))
        self.motion_check_ratio = ratio
        self.log(f"no-motion check over steps {n // 2}-{n - 1}: photometric error {ratio:.3f}x the identity "
                 f"warp's (warning at {t.motion_check_ratio:g}x or more)")
        if ratio >= t.motion_check_ratio:
            self.warn(f"the pose learns no motion: over steps {n // 2}-{n - 1} the photometric error is "
                      f"{ratio:.3f}x that of the identity warp (no motion) on the same batches (threshold "
                      f"{t.motion_check_ratio:g}; mean |t| {w[:, 2].mean():.4f}, rotation {w[:, 3].mean():.3f} deg). "
                      "Without a pose prior this recipe does not find the camera's motion: make one with "
                      f"scripts/align_pairs.py --dataset {t.dataset} --data-root DIR --out prior.pt and pass "
                      "--pose-prior prior.pt (docs/TRAINING.md, 'Training on your own video').")

    @property
    def deployed_model(self) -> CroCoDVO:
        """The weights that are evaluated and saved as 'model': the average when there is one."""
        return self.model if self.ema_model is None else self.ema_model

    @torch.no_grad()
    def _update_ema(self) -> None:
        if self.ema_model is None:
            return
        # The short-horizon start keeps the random initialisation from lingering in the average.
        decay = min(self.tcfg.ema_decay, (1.0 + self.step) / (10.0 + self.step))
        for avg, trained in self._ema_pairs:
            if avg.dtype.is_floating_point:
                avg.mul_(decay).add_(trained, alpha=1.0 - decay)
            else:
                avg.copy_(trained)

    def _prior_poses(self, batch) -> Optional[torch.Tensor]:
        """The prior's T_prev_cur for the batch while the bootstrap lasts, else None."""
        t = self.tcfg
        if self.pose_prior is None or (t.pose_prior_steps is not None and self.step >= t.pose_prior_steps):
            return None
        return self.pose_prior.lookup_batch(self._sequence_names, batch["index"]).to(self.dist.device)

    def _reduce(self, stats: Dict[str, float]) -> Dict[str, float]:
        if not self.dist.distributed:
            return stats
        keys = sorted(stats)
        t = torch.tensor([stats[k] for k in keys], dtype=torch.float64, device=self.dist.device)
        dist.all_reduce(t)
        return {k: float(v) / self.dist.world_size for k, v in zip(keys, t.tolist())}

    # ---- evaluation ----
    def evaluate(self) -> Optional[Dict[str, float]]:
        if self.eval_data is None or not self.dist.is_main:
            return None
        from .eval_metrics import evaluate_sequence
        frames, depths, poses = self.eval_data
        cap = self.tcfg.eval_max_depth or self.cfg.max_depth
        res = evaluate_sequence(self.deployed_model, frames, depths, poses, min_depth=1e-3, max_depth=cap)
        rec = {"type": "eval", "step": self.step, **res}
        self._write_metrics(rec)
        self.log(f"eval step {self.step}: " + ", ".join(f"{k} {res[k]:.4f}" for k in
                 ("abs_rel", "a1", "ate_rmse", "ate_rmse_zero_motion") if k in res))
        return res

    # ---- the loop ----
    def batches_from(self, step: int):
        """(epoch, batch) pairs from `step` on; the order depends on (seed, epoch) only."""
        while True:
            epoch, offset = divmod(step, self.steps_per_epoch)
            self.sampler.set_epoch(epoch)
            sampler = _SkipSampler(self.sampler, offset * self.local_batch)
            loader = torch.utils.data.DataLoader(self.train_set, batch_size=self.local_batch, sampler=sampler,
                                                 drop_last=True, num_workers=self.tcfg.num_workers)
            for batch in loader:
                yield epoch, batch
                step += 1
            # an epoch ends exactly at a multiple of steps_per_epoch (drop_last)

    def train(self) -> Dict[str, Any]:
        t = self.tcfg
        if self.dist.is_main:
            os.makedirs(t.out_dir, exist_ok=True)
            with open(os.path.join(t.out_dir, "train_config.json"), "w") as f:
                json.dump(t.to_dict(), f, indent=1)
        n_train = sum(p.numel() for p in self.model.parameters() if p.requires_grad)
        n_all = sum(p.numel() for p in self.model.parameters())
        self.log(f"training {self.cfg.name} {self.cfg.variant} {self.cfg.img_width}x{self.cfg.img_height}: "
                 f"{n_train}/{n_all} parameters trainable, {self.total_steps} steps "
                 f"({self.steps_per_epoch}/epoch, batch {t.batch_size} over {self.dist.world_size} ranks)")
        if self.step == 0 and t.eval_every and self.eval_data is not None:
            self.evaluate()
        t0 = time.time()
        last_t, last_step, acc = t0, self.step, []
        if self.step < self.total_steps:
            for epoch, batch in self.batches_from(self.step):
                acc.append(self.train_step(batch))
                if self.step % t.log_every == 0 or self.step == self.total_steps:
                    now = time.time()
                    keys = [k for k in acc[0] if all(k in a for a in acc)]  # pose_prior ends mid-window
                    mean = {k: float(np.mean([a[k] for a in acc])) for k in keys}
                    mean = self._reduce(mean)
                    rate = (self.step - last_step) * t.batch_size / max(now - last_t, 1e-9)
                    rec = {"type": "train", "step": self.step, "epoch": epoch, **mean,
                           "pairs_per_s": rate, "elapsed_s": now - t0}
                    self._write_metrics(rec)
                    self.log(f"step {self.step}/{self.total_steps} ep {epoch} loss {mean['loss']:.4f} "
                             f"(Lp^m {mean['photometric']:.4f} Lg {mean['geometric']:.4f} "
                             f"Ls {mean['smoothness']:.4f}) lr {mean['lr']:.2e} "
                             f"|t| {mean['trans_norm']:.4f} rot {mean['rot_deg']:.2f}deg "
                             + (f"prior {mean['pose_prior']:.3f} " if "pose_prior" in mean else "")
                             + f"{rate:.1f} pairs/s")
                    last_t, last_step, acc = now, self.step, []
                if t.eval_every and self.step % t.eval_every == 0 and self.step != self.total_steps:
                    self.evaluate()
                if t.ckpt_every and self.step % t.ckpt_every == 0:
                    self.save()
                if self.step >= self.total_steps:
                    break
        final = self.evaluate()
        path = self.save()
        if self.dist.distributed:
            dist.barrier()
        return {"step": self.step, "checkpoint": path, "eval": final, "wall_s": time.time() - t0}


def main_worker(tcfg: TrainConfig, quiet: bool = False) -> Dict[str, Any]:
    """What scripts/train.py runs in every process. A process group is destroyed here, after
    the last barrier: left to the interpreter's exit, gloo's worker threads are torn down after
    Python is gone and a rank now and then aborts (SIGABRT, "terminate called without an active
    exception") although the training finished. Not on an exception: destroying a group while
    another rank still waits in a collective can hang."""
    res = Trainer(tcfg, quiet=quiet).train()
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
    return res
