"""Shared pieces of the peer comparison (bench/peers/): paths, the PyTorch model at a resolution,
deterministic inputs, raw tensor files, the JSON-lines worker protocol.

Every runtime runs the same weights: one randomised checkpoint per (config, variant), made by
scripts/make_random_checkpoint.py; the .dvo files are converted from it at each resolution
(dvo_convert --width/--height, cosine tables recomputed for the grid), and the PyTorch model is
built at that resolution from the same state dict (its cosine tables are computed by the model
itself, the same function the converter uses).
"""
from __future__ import annotations

import json
import os
import sys
from typing import Tuple

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
for _p in (os.path.join(ROOT, "models"), os.path.join(ROOT, "converter"), os.path.join(ROOT, "scripts")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

POS_EMBED_BUFFERS = ("enc_pos_embed", "dec_pos_embed")


def parse_res(s: str) -> Tuple[int, int]:
    """'320x256' -> (320, 256): width, height."""
    w, h = s.lower().split("x")
    return int(w), int(h)


def variant_slug(variant: str) -> str:
    """A file-name-safe variant: dvo+dpt+ad -> dvo-dpt-ad, dvo-dpt(e) -> dvo-dpt_e."""
    return variant.replace("+", "-").replace("(", "_").replace(")", "")


def load_model_at(ckpt_path: str, width: int, height: int):
    """The checkpoint's CroCoDVO rebuilt at width x height (eval mode), its weights loaded strictly
    except the cosine position tables, which the model computes for its own grid."""
    import torch
    from crocodvo.checkpoint import load_training_checkpoint
    from crocodvo.model import CroCoDVO

    cfg, state, _ = load_training_checkpoint(ckpt_path)
    cfg = cfg.replace(img_width=width, img_height=height)
    cfg.validate()
    model = CroCoDVO(cfg)
    own = model.state_dict()
    keep = {k: v for k, v in state.items() if not (k in POS_EMBED_BUFFERS and own[k].shape != v.shape)}
    missing, unexpected = model.load_state_dict(keep, strict=False)
    missing = [k for k in missing if k not in POS_EMBED_BUFFERS]
    if missing or unexpected:
        raise ValueError(f"{ckpt_path}: missing {missing}, unexpected {unexpected}")
    with torch.no_grad():  # same-grid tables: the checkpoint's; other grids: the model's own
        for k in POS_EMBED_BUFFERS:
            if k in state and own[k].shape == state[k].shape:
                getattr(model, k).copy_(state[k])
    return cfg, model.eval()


def make_inputs(width: int, height: int, seed: int = 0):
    """Two normalised frames [1, 3, H, W] (cur, prev): random uint8 pixels through the model's
    normalisation (ImageNet mean/std). The content does not change any runtime's speed."""
    import torch
    from crocodvo.config import IMAGENET_MEAN, IMAGENET_STD

    g = torch.Generator().manual_seed(seed)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    out = []
    for _ in range(2):
        px = torch.randint(0, 256, (1, 3, height, width), generator=g, dtype=torch.uint8)
        out.append(((px.float() / 255.0 - mean) / std).contiguous())
    return out[0], out[1]


def write_f32(path: str, *arrays) -> None:
    """Raw little-endian float32, the arrays back to back (what run_ort.js reads and writes)."""
    import numpy as np
    with open(path, "wb") as f:
        for a in arrays:
            f.write(np.ascontiguousarray(np.asarray(a, dtype="<f4")).tobytes())


def read_f32(path: str, *sizes):
    import numpy as np
    flat = np.fromfile(path, dtype="<f4")
    if flat.size != sum(sizes):
        raise ValueError(f"{path}: {flat.size} floats, expected {sum(sizes)}")
    out, at = [], 0
    for n in sizes:
        out.append(flat[at:at + n])
        at += n
    return out


def rel_l2(a, b) -> float:
    import numpy as np
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-30))


def emit(obj) -> None:
    """One JSON line on stdout (the worker protocol of run_bench.py)."""
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def serve(run_once, ready: dict) -> None:
    """The worker loop: print `ready`, then answer "run N" with N timed calls of run_once()
    (each returns milliseconds) and "quit" or EOF by returning."""
    emit(dict(ready, event="ready"))
    for line in sys.stdin:
        line = line.strip()
        if line == "quit":
            return
        if not line.startswith("run "):
            emit({"event": "error", "message": f"unknown command: {line}"})
            continue
        n = int(line[4:])
        emit({"event": "samples", "samples": {"latency_ms": [run_once() for _ in range(n)]},
              "memory": resident_memory()})


def resident_memory() -> dict:
    out = {}
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    k, v = line.split(":")
                    out["vm_rss_kib" if k == "VmRSS" else "vm_hwm_kib"] = int(v.split()[0])
    except OSError:
        pass
    return out
