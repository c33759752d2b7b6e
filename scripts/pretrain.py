#!/usr/bin/env -S /usr/bin/python3
"""CroCo pretraining (masked cross-view completion) at small scale (models/crocodvo/pretrain.py).

    scripts/pretrain.py --data-root DIR [--dataset synthetic] [--config crocodvo-small]
        [--steps 1000] [--batch-size 8] [--lr 1.5e-4] [--mask-ratio 0.9] [--norm-pix-loss]
        [--strides 3 6 9] -o runs/pretrain/croco_small.pth

Writes {'model', 'croco_kwargs'} (the CroCo v2 release layout: mask_token, prediction_head and
the backbone under CroCo's names); use it with scripts/train.py --croco-checkpoint.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "models"))


def main(argv=None) -> int:
    from crocodvo.config import CONFIG_NAMES
    from crocodvo.data import DATASET_KINDS
    from crocodvo.pretrain import PretrainConfig, pretrain
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data-root", required=True)
    p.add_argument("--dataset", default="synthetic", choices=DATASET_KINDS)
    p.add_argument("--config", dest="model_config", default="crocodvo-small", choices=CONFIG_NAMES)
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=1.5e-4)
    p.add_argument("--mask-ratio", type=float, default=0.9)
    p.add_argument("--norm-pix-loss", action="store_true")
    p.add_argument("--strides", nargs="+", type=int, default=[3, 6, 9])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int)
    p.add_argument("-o", "--out", required=True)
    a = p.parse_args(argv)
    over = {}
    if a.width:
        over["img_width"] = a.width
    if a.height:
        over["img_height"] = a.height
    pc = PretrainConfig(model_config=a.model_config, model_overrides=over, dataset=a.dataset,
                        data_root=a.data_root, strides=a.strides, mask_ratio=a.mask_ratio,
                        norm_pix_loss=a.norm_pix_loss, steps=a.steps, batch_size=a.batch_size, lr=a.lr,
                        seed=a.seed, out=a.out, threads=a.threads)
    print(json.dumps(pretrain(pc), indent=1))
    return 0


if __name__ == "__main__":
    from crocodvo.errors import run_cli
    sys.exit(run_cli("pretrain", main))
