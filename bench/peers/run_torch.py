#!/usr/bin/env -S /usr/bin/python3
"""PyTorch (Debian's build, OpenBLAS) on the pair model: CroCoDVO.forward(cur, prev).

    run_torch.py CHECKPOINT.pth --res WxH [--threads 2] [--warmup 1]

Serve mode only (bench/peers/run_bench.py): loads the checkpoint at the resolution, sets
torch.set_num_threads(THREADS), warms up, prints {"event": "ready", ...}, then answers "run N" on
stdin with N latencies in ms (torch.inference_mode, both frames encoded per pair, as ONNX Runtime
runs the exported graph) and "quit" by exiting.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import peerlib  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--res", required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--warmup", type=int, default=1)
    args = p.parse_args(argv)

    import torch
    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    w, h = peerlib.parse_res(args.res)
    t0 = time.perf_counter()
    cfg, model = peerlib.load_model_at(args.checkpoint, w, h)
    load_ms = (time.perf_counter() - t0) * 1e3
    cur, prev = peerlib.make_inputs(w, h, seed=7)

    def once() -> float:
        t = time.perf_counter()
        with torch.inference_mode():
            out = model(cur, prev)
        _ = out.depth, out.pose6
        return (time.perf_counter() - t) * 1e3

    for _ in range(args.warmup):
        once()
    peerlib.serve(once, {"runtime": "pytorch", "version": torch.__version__, "model_load_ms": load_ms,
                         "threads": torch.get_num_threads(), "blas": _blas(torch),
                         "memory": peerlib.resident_memory()})
    return 0


def _blas(torch) -> str:
    """The BLAS library the process mapped (Debian's torch links libblas.so.3, an alternative)."""
    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if "blas" in line.lower() and "/" in line}
        return ", ".join(sorted(os.path.basename(p) for p in libs)) or "none mapped"
    except OSError:
        return "unknown"


if __name__ == "__main__":
    sys.exit(main())
