#!/usr/bin/env -S /usr/bin/python3
"""Self-supervised CroCo-DVO finetuning (models/crocodvo/train.py).

    scripts/train.py --preset tum --data-root /data/tum --out runs/tum \
        [--croco-checkpoint CroCo.pth] [--variant dvo+dpt+ad] [--eval-root /data/tum/fr3_walking]
    torchrun --nproc_per_node 8 scripts/train.py --preset kitti --data-root /data/kitti_raw \
        --split-file splits/eigen_zhou/train_files.txt --out runs/kitti
    scripts/align_pairs.py --data-root DIR --out DIR/pose_prior.pt --jobs 2
    scripts/train.py --preset synthetic-small --data-root DIR --pose-prior DIR/pose_prior.pt \
        --eval-root DIR/val --out runs/small          (scripts/make_trained_model.sh)

    scripts/align_pairs.py --dataset folder --data-root MY_FRAMES --out MY_FRAMES/prior.pt
    scripts/train.py --preset folder --data-root MY_FRAMES --pose-prior MY_FRAMES/prior.pt --out runs/mine

Presets: nyuv2, tum, bonn, kitti, gibson, ddad (the paper's recipes), synthetic-small (the
bundled model's CPU recipe) and folder (that recipe on your own frames: a folder of images with
intrinsics.txt, 'fx fy cx cy width height'; docs/TRAINING.md). Any option overrides the preset.
--resume auto continues from OUT/checkpoint.pth, on the checkpoint's learning-rate schedule
(--resume-schedule stretch lays it over a new --max-steps). --set key=value sets any
TrainConfig field (JSON value).

Bad input (an unreadable image, a malformed intrinsics file, frames of several sizes without
--resize-frames, a refused checkpoint, an unknown option value) stops it with one line on
stderr and exit status 2. Warnings ("train: warning: ...") say when a run will not do what it
looks like: a frozen random backbone, or no motion learnt without a pose prior.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "models"))


def parse_args(argv=None):
    from crocodvo.config import CONFIG_NAMES, VARIANTS
    from crocodvo.data import DATASET_KINDS
    from crocodvo.train import PRESET_NAMES
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--preset", default="custom", choices=("custom",) + PRESET_NAMES)
    p.add_argument("--dataset", choices=DATASET_KINDS)
    p.add_argument("--data-root")
    p.add_argument("--split-file")
    p.add_argument("--sequences", nargs="+", help="sequence folder names under --data-root")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"))
    p.add_argument("--strides", nargs="+", type=int)
    p.add_argument("--resize-frames", dest="resize_frames", action="store_const", const=True,
                   help="accept frames of several sizes in a sequence: each is resized to --width x --height "
                        "with its intrinsics scaled for its own size (the intrinsics file must give its width height)")
    p.add_argument("--eval-root")
    p.add_argument("--eval-sequences", nargs="+")
    p.add_argument("--eval-max-frames", type=int)
    p.add_argument("--eval-every", type=int)
    p.add_argument("--config", dest="model_config", choices=CONFIG_NAMES)
    p.add_argument("--variant", choices=VARIANTS)
    p.add_argument("--width", dest="img_width", type=int)
    p.add_argument("--height", dest="img_height", type=int)
    p.add_argument("--max-depth", type=float)
    p.add_argument("--croco-checkpoint", help="official CroCo weights (CroCo.pth, CroCo_V2_*.pth)")
    p.add_argument("--init-checkpoint", help="a CroCo-DVO training checkpoint to start from")
    p.add_argument("--pose-prior", help="poses from scripts/align_pairs.py to bootstrap the training (docs/TRAINING.md)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--freeze-backbone", dest="freeze_backbone", action="store_const", const=True)
    g.add_argument("--full-finetune", dest="freeze_backbone", action="store_const", const=False,
                   help="train every weight even for a +ad variant")
    p.add_argument("--epochs", type=int)
    p.add_argument("--max-steps", type=int)
    p.add_argument("--batch-size", type=int, help="global batch (split over the ranks)")
    p.add_argument("--lr", type=float)
    p.add_argument("--seed", type=int)
    p.add_argument("--threads", type=int)
    p.add_argument("--num-workers", type=int)
    p.add_argument("--out", dest="out_dir")
    p.add_argument("--resume", help="checkpoint path or 'auto'")
    p.add_argument("--resume-schedule", choices=("original", "stretch"),
                   help="the lr schedule of a resumed run: the checkpoint's length (original, the default; "
                        "steps past it run at the schedule's end value) or laid over the new --max-steps (stretch)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.add_argument("--quiet", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> int:
    from crocodvo.errors import report, warnings_as_lines
    from crocodvo.train import make_train_config
    warnings_as_lines("train")
    a = parse_args(argv)
    over = {k: v for k, v in vars(a).items()
            if k not in ("preset", "set", "print_config", "quiet") and v is not None}
    for kv in a.set:
        key, _, val = kv.partition("=")
        try:
            over[key] = json.loads(val)
        except json.JSONDecodeError:
            over[key] = val
    try:
        tcfg = make_train_config(a.preset, **over)
    except (ValueError, TypeError) as e:
        return report("train", e)
    if a.print_config:
        print(json.dumps(tcfg.to_dict(), indent=1))
        return 0
    import torch.distributed as dist
    from crocodvo.errors import InputError
    from crocodvo.safe_load import UnsafeCheckpointError
    from crocodvo.train import Trainer
    debug = bool(os.environ.get("CROCODVO_TRACEBACK"))
    try:
        # Building the trainer reads and checks everything it was given: the data (every
        # frame's header, the intrinsics), the checkpoints (restricted unpickling), the options.
        trainer = Trainer(tcfg, quiet=a.quiet)
    except (ValueError, TypeError, KeyError, OSError, UnsafeCheckpointError) as e:
        if debug:
            raise
        return report("train", e)
    try:
        res = trainer.train()
    except (InputError, OSError) as e:  # a frame that decodes badly, a full disk: not a bug of the trainer
        if debug:
            raise
        return report("train", e)
    # As main_worker: the process group destroyed after the last barrier (crocodvo.train.main_worker).
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps({"step": res["step"], "checkpoint": res["checkpoint"], "wall_s": round(res["wall_s"], 1),
                          "eval": res["eval"]}, indent=1))
    return 0


if __name__ == "__main__":
    from crocodvo.errors import run_cli
    sys.exit(run_cli("train", main))
