#!/usr/bin/env -S /usr/bin/python3
"""Self-supervised CroCo-DVO finetuning (models/crocodvo/train.py).

    scripts/train.py --preset tum --data-root /data/tum --out runs/tum \
        [--croco-checkpoint CroCo.pth] [--variant dvo+dpt+ad] [--eval-root /data/tum/fr3_walking]
    torchrun --nproc_per_node 8 scripts/train.py --preset kitti --data-root /data/kitti_raw \
        --split-file splits/eigen_zhou/train_files.txt --out runs/kitti
    scripts/align_pairs.py --data-root DIR --out DIR/pose_prior.pt --jobs 2
    scripts/train.py --preset synthetic-small --data-root DIR --pose-prior DIR/pose_prior.pt \
        --eval-root DIR/val --out runs/small          (scripts/make_trained_model.sh)

Presets: nyuv2, tum, bonn, kitti, gibson, ddad (the paper's recipes) and synthetic-small (the
bundled model's CPU recipe). Any option overrides the preset. --resume auto continues from
OUT/checkpoint.pth. --set key=value sets any TrainConfig field (JSON value).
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
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.add_argument("--quiet", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> int:
    from crocodvo.train import main_worker, make_train_config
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
        print(f"train: error: {e}", file=sys.stderr)
        return 2
    if a.print_config:
        print(json.dumps(tcfg.to_dict(), indent=1))
        return 0
    from crocodvo.safe_load import UnsafeCheckpointError
    try:
        res = main_worker(tcfg, quiet=a.quiet)
    except UnsafeCheckpointError as e:  # --croco-checkpoint / --init-checkpoint / --resume / --pose-prior
        print(f"train: error: {e}", file=sys.stderr)
        return 2
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps({"step": res["step"], "checkpoint": res["checkpoint"], "wall_s": round(res["wall_s"], 1),
                          "eval": res["eval"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
