#!/usr/bin/env -S /usr/bin/python3
"""A randomised CroCo-DVO training checkpoint (and optionally its .dvo), for demos and benches.

    scripts/make_random_checkpoint.py --config crocodvo-small --variant dvo+dpt+ad \
        [--pos-embed cosine|RoPE100] [--seed 0] -o model.pth [--dvo model.dvo]

Builds crocodvo.model.CroCoDVO (models/)(get_config(NAME, VARIANT, pos_embed=...)), applies
randomize_for_tests(model, SEED) (non-trivial, deterministic weights: every tensor matters), and
saves it with checkpoint.save_training_checkpoint ({'model', 'dvo_config'}), the layout
converter/dvo_convert reads.  With --dvo the checkpoint is also converted: "a converted
reference model" with no training behind it.  Same arguments, same bytes.
"""
from __future__ import annotations

import argparse
import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _p in (os.path.join(_ROOT, "models"), os.path.join(_ROOT, "converter")):
    if _p not in sys.path:
        sys.path.insert(0, _p)


def make_random_checkpoint(path: str, config: str, variant: str, pos_embed: str = None, seed: int = 0):
    """Writes the checkpoint; returns (cfg, model)."""
    import torch
    from crocodvo.checkpoint import save_training_checkpoint
    from crocodvo.config import get_config
    from crocodvo.model import CroCoDVO, randomize_for_tests

    torch.manual_seed(seed)
    overrides = {} if pos_embed is None else {"pos_embed": pos_embed}
    cfg = get_config(config, variant, **overrides)
    model = randomize_for_tests(CroCoDVO(cfg), seed).eval()
    save_training_checkpoint(path, model, cfg)
    return cfg, model


def main(argv=None) -> int:
    from crocodvo.config import CONFIG_NAMES, VARIANTS
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="crocodvo-small", choices=CONFIG_NAMES)
    p.add_argument("--variant", default="dvo+dpt+ad", choices=VARIANTS)
    p.add_argument("--pos-embed", default=None, help="cosine or RoPE<base> (default: the config's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("-o", "--output", required=True, help="checkpoint path (.pth)")
    p.add_argument("--dvo", help="also convert to this .dvo file")
    args = p.parse_args(argv)
    try:
        cfg, _ = make_random_checkpoint(args.output, args.config, args.variant, args.pos_embed, args.seed)
        print(f"make_random_checkpoint: wrote {args.output} ({cfg.name} {cfg.variant}, {cfg.pos_embed}, "
              f"seed {args.seed}, {cfg.img_width}x{cfg.img_height})")
        if args.dvo:
            from dvo_convert import convert
            convert(args.output, args.dvo, quiet=False)
    except ValueError as e:
        print(f"make_random_checkpoint: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    from crocodvo.errors import run_cli
    sys.exit(run_cli("make_random_checkpoint", main))
