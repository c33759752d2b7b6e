#!/usr/bin/env -S /usr/bin/python3
"""The Arm side-by-side: our stream frame and ONNX Runtime's aarch64 build, predicted by the same
method (bench/arm/predict.py), with the ratio columns of docs/PERFORMANCE.md.

    bench/arm/predict_peers.py DIR [--rows dvo-int8-dpt,dvo-fp16,ort-fp32,ort-int8] [--fresh]

DIR is one resolution of the peer harness's models (bench/peers/make_models.py:
out/peers/CONFIG_VARIANT/WxH). Each row is predicted once and kept in DIR/arm/ROW.json (a row
whose JSON is newer than its model file and, for dvo rows, the cross-built dvo_bench, is not
re-run unless --fresh). The rows:
  dvo-int8-dpt, dvo-int8, dvo-fp16, dvo-fp32: dvo_bench, stream, 2 threads, on qemu -cpu
    neoverse-n1 (the dispatch picks arm_dotprod, the family of the Cortex-A76 / A55 / A78);
  ort-fp32, ort-int8: ONNX Runtime's aarch64 build (onnxruntime-node under Debian's node:arm64,
    bench/arm/node_arm64.sh), pair model, 2 intra-op threads that do not spin; ort-fp32-stream,
    ort-int8-stream: its encoder and decoder graphs, encoding once per frame.
Cost on the 2-core build machine, ViT-B 320x256: 2 min for dvo-int8-dpt, 11 min for dvo-fp16
(qemu emulates the fp16 conversions slowly), 10 min for ort-int8, 26 min for ort-fp32 (an ONNX
Runtime row runs its model twice under the counter); crocodvo-small 160x128: a few minutes in all.
Small models want --ort-warmup 1 --ort-frames 1,3: their frame is not much larger than what
node's JIT does on a first run.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
DVO_FILES = {"dvo-int8-dpt": "model_int8-dpt.dvo", "dvo-int8": "model_int8.dvo", "dvo-fp16": "model_fp16.dvo",
             "dvo-fp32": "model_fp32.dvo"}
ORT_FILES = {"ort-fp32": ["model.onnx"], "ort-int8": ["model_int8.onnx"],
             "ort-fp32-stream": ["stream_encoder.onnx", "stream_decoder.onnx"],
             "ort-int8-stream": ["stream_encoder_int8.onnx", "stream_decoder_int8.onnx"]}
MCPUS = "cortex-a76,cortex-a55,neoverse-n1,neoverse-v1"


def res_of(d: str) -> str:
    return os.path.basename(os.path.normpath(d))


def row_command(row: str, d: str, node_root: str, ort_warmup: int, ort_frames: str) -> tuple:
    """(predict.py arguments, the files the row reads: a newer one makes its JSON stale)."""
    if row in DVO_FILES:
        f = os.path.join(d, DVO_FILES[row])
        bench = os.path.join(ROOT, "build", "aarch64", "bench", "dvo_bench")
        return [f, "--threads", "2", "--frames", "2", "--mcpu", MCPUS], [f, bench]
    files = [os.path.join(d, x) for x in ORT_FILES[row]]
    model = (f"--model {files[0]}" if len(files) == 1 else f"--encoder {files[0]} --decoder {files[1]}")
    cmd = (f"{node_root}/usr/bin/node {HERE}/../peers/run_ort.js {model} --res {res_of(d)} --threads 2 "
           f"--warmup {ort_warmup} --frames FRAMES --no-spin")
    return ["--command", cmd, "--frames-between", ort_frames, "--sysroot", node_root, "--mcpu", MCPUS], files


def predicted_row(row: str, d: str, node_root: str, fresh: bool, ort_warmup: int, ort_frames: str) -> dict:
    out_dir = os.path.join(d, "arm")
    os.makedirs(out_dir, exist_ok=True)
    js = os.path.join(out_dir, row + ".json")
    args, files = row_command(row, d, node_root, ort_warmup, ort_frames)
    missing = [f for f in files if not os.path.exists(f)]
    if missing:
        return {"row": row, "missing": missing}
    if fresh or not os.path.exists(js) or any(os.path.getmtime(f) > os.path.getmtime(js) for f in files):
        print(f"predict_peers: {row} ...", flush=True)
        subprocess.run([sys.executable, os.path.join(HERE, "predict.py"), *args, "--json", js,
                        "--work", os.path.join(ROOT, "build", "predict", f"{res_of(d)}_{row}")], check=True)
    with open(js) as f:
        j = json.load(f)
    frame = next(s for s in j["stages"] if s["stage"] == "frame")
    return {"row": row, "frame": frame, "coverage": j["coverage"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dir")
    p.add_argument("--rows", default="dvo-int8-dpt,dvo-fp16,ort-fp32,ort-int8")
    p.add_argument("--node-root", default=os.path.join(ROOT, "build", "predict", "node-arm64"))
    p.add_argument("--fresh", action="store_true")
    p.add_argument("--ort-warmup", type=int, default=0,
                   help="ONNX Runtime's untimed runs before the counted ones (1 for small models, whose "
                        "frame is not much larger than the JIT's first-run work)")
    p.add_argument("--ort-frames", default="1,2", help="the two frame counts whose difference is one row")
    a = p.parse_args(argv)
    rows = a.rows.split(",")
    if any(r.startswith("ort") for r in rows) and not os.path.exists(os.path.join(a.node_root, "usr/bin/node")):
        subprocess.run(["bash", os.path.join(HERE, "node_arm64.sh"), a.node_root], check=True)
    got = [predicted_row(r, a.dir, a.node_root, a.fresh, a.ort_warmup, a.ort_frames) for r in rows]
    cpus = MCPUS.split(",")
    base = {g["row"]: g["frame"]["cortex-a76"]["ms"] for g in got if "frame" in g}
    print(f"predicted per frame, {a.dir}, 2 cores (ms at "
          + ", ".join(f"{c} {got[0]['frame'][c]['clock_ghz']:.1f} GHz" for c in cpus if "frame" in got[0]) + ")")
    print(f"  {'row':<16} {'Minsn':>9} " + " ".join(f"{c:>12}" for c in cpus)
          + "  A76 x ORT fp32 pair  A76 x ORT int8 pair")
    for g in got:
        if "frame" not in g:
            print(f"  {g['row']:<16} missing {', '.join(g['missing'])}")
            continue
        f = g["frame"]
        line = f"  {g['row']:<16} {f['instructions'] / 1e6:>9.0f} " + " ".join(f"{f[c]['ms']:>12.1f}" for c in cpus)
        for peer in ("ort-fp32", "ort-int8"):
            line += f"  {f['cortex-a76']['ms'] / base[peer]:>19.2f}" if peer in base else f"  {'-':>19}"
        print(line)
    with open(os.path.join(a.dir, "arm", "table.json"), "w") as f:
        json.dump(got, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
