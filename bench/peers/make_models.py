#!/usr/bin/env -S /usr/bin/python3
"""Builds every model file the peer comparison runs, from one randomised checkpoint per
(config, variant), and writes a manifest for run_bench.py.

    make_models.py --config crocodvo-base --variant dvo+dpt+ad --res 320x256 [--res ...]
                   [--workdir out/peers] [--seed 0] [--fresh]

Per (config, variant): WORKDIR/CONFIG_VARIANT/model.pth (scripts/make_random_checkpoint.py).
Per resolution, in WORKDIR/CONFIG_VARIANT/WxH/:
  model_fp32.dvo (dvo_convert --width W --height H), model_fp16.dvo and model_int8.dvo when the
  converter supports them (else recorded as not supported, with its message), model.onnx (pair
  form, export_onnx.py; its outputs are checked against PyTorch with ONNX Runtime: relative L2
  within 1e-3), model_int8.onnx (quantize_onnx.py, the MatMuls; its error against PyTorch is
  recorded), model_int8_convs.onnx (the MatMuls and the Convs), and the stream form:
  stream_{encoder,decoder}.onnx (checked within 1e-3) and stream_{encoder,decoder}_int8.onnx
  (the MatMuls). model_int8-dpt.dvo: int8 with the DPT head int8 too.
Files already there from the same checkpoint are reused unless --fresh.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import peerlib  # noqa: E402

NODE = os.environ.get("NODE", "node")
ONNX_TOLERANCE = 1e-3


def log(msg: str) -> None:
    print(f"make_models: {msg}", flush=True)


def run(cmd, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, **kw)


def make_checkpoint(path: str, config: str, variant: str, seed: int) -> None:
    from make_random_checkpoint import make_random_checkpoint
    make_random_checkpoint(path, config, variant, None, seed)


# The .dvo files timed, by row name: dvo_convert's options. int8-dpt is int8 with the DPT head
# int8 too, what --auto-precision keeps on the bundled trained model (docs/QUANTIZATION.md); on
# these random weights it is timed for its speed, its accuracy is not the budget's.
DVO_FILES = {"fp32": ["--precision", "fp32"], "fp16": ["--precision", "fp16"], "int8": ["--precision", "int8"],
             "int8-dpt": ["--precision", "int8", "--stage-precision", "dpt=int8"]}


def dvo_files(variant: str):
    """The rows of DVO_FILES a variant has: int8-dpt only with a DPT head (else it is int8)."""
    return [p for p in DVO_FILES if p != "int8-dpt" or "dpt" in variant]


def convert(ckpt: str, out: str, w: int, h: int, precision: str) -> dict:
    cmd = [sys.executable, os.path.join(peerlib.ROOT, "converter", "dvo_convert.py"), ckpt, "-o", out,
           "--width", str(w), "--height", str(h), *DVO_FILES[precision], "--quiet"]
    r = run(cmd)
    if r.returncode != 0:
        if os.path.exists(out):
            os.remove(out)
        msg = " ".join((r.stderr or r.stdout).split())
        return {"path": None, "status": "not supported by this build", "message": msg}
    return {"path": out, "status": "ok"}


def ort_model_args(graph) -> list:
    """run_ort.js's model options: a pair graph's path, or the (encoder, decoder) paths of a stream."""
    if isinstance(graph, str):
        return ["--model", graph]
    return ["--encoder", graph[0], "--decoder", graph[1]]


def ort_run(graph, w: int, h: int, inputs_bin: str, out_bin: str) -> None:
    r = run([NODE, os.path.join(peerlib.HERE, "run_ort.js"), *ort_model_args(graph), "--res", f"{w}x{h}",
             "--check", inputs_bin, "--out", out_bin])
    if r.returncode != 0:
        raise RuntimeError(f"run_ort.js --check {graph} failed: {r.stderr.strip()}")


def check_onnx(model, cfg, onnx_paths, tmp: str) -> dict:
    """Runs PyTorch and ONNX Runtime on the same pair; returns relative L2 errors per file."""
    import torch
    w, h = cfg.img_width, cfg.img_height
    cur, prev = peerlib.make_inputs(w, h, seed=99)
    with torch.inference_mode():
        ref = model(cur, prev)
    inputs_bin = os.path.join(tmp, "check_inputs.bin")
    peerlib.write_f32(inputs_bin, cur.numpy(), prev.numpy())
    errs = {}
    for key, path in onnx_paths.items():
        out_bin = os.path.join(tmp, f"check_{key}.bin")
        ort_run(path, w, h, inputs_bin, out_bin)
        depth, pose6 = peerlib.read_f32(out_bin, w * h, 6)
        errs[key] = {"depth_rel_l2": peerlib.rel_l2(depth, ref.depth.numpy()),
                     "pose6_rel_l2": peerlib.rel_l2(pose6, ref.pose6.numpy())}
        os.remove(out_bin)
    os.remove(inputs_bin)
    return errs


def int8_graph(src: str, dst: str, convs: bool) -> dict:
    """quantize_onnx.py's rewrite of src into dst: the MatMuls, and with convs the Convs too."""
    import onnx
    from quantize_onnx import float_weight_convs, float_weight_matmuls, quantize_convs, quantize_matmuls
    m = onnx.load(src)
    counts = {"matmuls_total": sum(1 for n in m.graph.node if n.op_type == "MatMul"),
              "convs_total": sum(1 for n in m.graph.node if n.op_type == "Conv")}
    m, counts["matmuls_rewritten"] = quantize_matmuls(m)
    if convs:
        m, counts["convs_rewritten"] = quantize_convs(m)
        if float_weight_convs(m):
            raise RuntimeError(f"{src}: float weight Convs left after the int8 rewrite")
    if float_weight_matmuls(m):
        raise RuntimeError(f"{src}: float weight MatMuls left after the int8 rewrite")
    onnx.save(m, dst)
    return counts


def add_strong_peers(e: dict, ckpt: str, d: str, fresh: bool) -> list:
    """ONNX Runtime at its strongest, where missing: the pair graph with its convolutions int8 too,
    and the stream form (encoder graph + decoder graph, the caller keeping the previous frame's
    tokens) in fp32 and int8. The stream's int8 graphs quantise the MatMuls only: ONNX Runtime
    1.30's ConvInteger is slower than its float Conv (docs/PERFORMANCE.md), so that is its faster
    int8. Each checked against PyTorch like the pair graphs. Returns what it made."""
    from export_onnx import export_stream
    keys = ("int8_convs", "stream_fp32", "stream_int8")
    if not fresh and all(k in e["onnx"] for k in keys):
        return []
    w, h = e["width"], e["height"]
    cfg, model = peerlib.load_model_at(ckpt, w, h)
    made = {"int8_convs": os.path.join(d, "model_int8_convs.onnx"),
            "stream_fp32": (os.path.join(d, "stream_encoder.onnx"), os.path.join(d, "stream_decoder.onnx")),
            "stream_int8": (os.path.join(d, "stream_encoder_int8.onnx"), os.path.join(d, "stream_decoder_int8.onnx"))}
    counts = {"int8_convs": int8_graph(e["onnx"]["fp32"]["path"], made["int8_convs"], True)}
    export_stream(model, cfg, *made["stream_fp32"])
    counts["stream_int8"] = {part: int8_graph(src, dst, False) for part, src, dst in
                             zip(("encoder", "decoder"), made["stream_fp32"], made["stream_int8"])}
    errs = check_onnx(model, cfg, made, d)
    bad = {k: v for k, v in errs["stream_fp32"].items() if not v <= ONNX_TOLERANCE}
    if bad:
        raise RuntimeError(f"{made['stream_fp32']}: ONNX Runtime output differs from PyTorch: {bad}")
    for k, graph in made.items():
        e["onnx"][k] = {"path": graph, "status": "ok", "check": errs[k], **({"counts": counts[k]} if k in counts else {})}
    return list(made)


def build(config: str, variant: str, resolutions, workdir: str, seed: int, fresh: bool) -> dict:
    from export_onnx import export
    from quantize_onnx import quantize_matmuls, float_weight_matmuls
    import onnx

    base = os.path.join(workdir, f"{config}_{peerlib.variant_slug(variant)}")
    os.makedirs(base, exist_ok=True)
    ckpt = os.path.join(base, "model.pth")
    stamp = os.path.join(base, "checkpoint.json")
    want = {"config": config, "variant": variant, "seed": seed}
    if fresh or not os.path.exists(ckpt) or not os.path.exists(stamp) or json.load(open(stamp)) != want:
        t = time.time()
        make_checkpoint(ckpt, config, variant, seed)
        json.dump(want, open(stamp, "w"))
        for res in resolutions:  # files of an older checkpoint are stale
            d = os.path.join(base, res)
            for f in os.listdir(d) if os.path.isdir(d) else []:
                os.remove(os.path.join(d, f))
        log(f"{config} {variant}: checkpoint {ckpt} ({time.time() - t:.1f} s)")
    entries = []
    for res in resolutions:
        w, h = peerlib.parse_res(res)
        d = os.path.join(base, f"{w}x{h}")
        os.makedirs(d, exist_ok=True)
        meta_path = os.path.join(d, "models.json")
        if os.path.exists(meta_path) and not fresh:
            e = json.load(open(meta_path))
            retried = []
            for prec in dvo_files(variant):  # the converter may support it by now
                if prec not in e["dvo"] or e["dvo"][prec]["status"] != "ok":
                    e["dvo"][prec] = convert(ckpt, os.path.join(d, f"model_{prec}.dvo"), w, h, prec)
                    retried.append(f"{prec} {e['dvo'][prec]['status']}")
            retried += add_strong_peers(e, ckpt, d, False)
            json.dump(e, open(meta_path, "w"), indent=1)
            entries.append(e)
            log(f"{config} {variant} {w}x{h}: reusing {d}" + (f" (retried {', '.join(retried)})" if retried else ""))
            continue
        t = time.time()
        e = {"config": config, "variant": variant, "res": f"{w}x{h}", "width": w, "height": h,
             "checkpoint": ckpt, "dvo": {}, "onnx": {}}
        for prec in dvo_files(variant):
            e["dvo"][prec] = convert(ckpt, os.path.join(d, f"model_{prec}.dvo"), w, h, prec)
        if e["dvo"]["fp32"]["status"] != "ok":
            raise RuntimeError(f"dvo_convert fp32 failed: {e['dvo']['fp32']['message']}")
        cfg, model = peerlib.load_model_at(ckpt, w, h)
        fp32 = os.path.join(d, "model.onnx")
        export(model, cfg, fp32)
        m = onnx.load(fp32)
        n_matmul = sum(1 for n in m.graph.node if n.op_type == "MatMul")
        m, rewritten = quantize_matmuls(m)
        left = float_weight_matmuls(m)
        if left:
            raise RuntimeError(f"{fp32}: {left} float weight MatMuls left after the int8 rewrite")
        int8 = os.path.join(d, "model_int8.onnx")
        onnx.save(m, int8)
        del m
        errs = check_onnx(model, cfg, {"fp32": fp32, "int8": int8}, d)
        e["onnx"]["fp32"] = {"path": fp32, "status": "ok", "check": errs["fp32"]}
        e["onnx"]["int8"] = {"path": int8, "status": "ok", "check": errs["int8"],
                             "matmuls_rewritten": rewritten, "matmuls_total": n_matmul}
        bad = {k: v for k, v in errs["fp32"].items() if not v <= ONNX_TOLERANCE}
        if bad:
            raise RuntimeError(f"{fp32}: ONNX Runtime output differs from PyTorch: {bad}")
        add_strong_peers(e, ckpt, d, True)
        json.dump(e, open(meta_path, "w"), indent=1)
        entries.append(e)
        log(f"{config} {variant} {w}x{h}: dvo fp32; fp16 {e['dvo']['fp16']['status']}; int8 "
            f"{e['dvo']['int8']['status']}; onnx fp32 (vs PyTorch: depth {errs['fp32']['depth_rel_l2']:.1e}, "
            f"pose {errs['fp32']['pose6_rel_l2']:.1e}); onnx int8 ({rewritten}/{n_matmul} MatMuls; depth "
            f"{errs['int8']['depth_rel_l2']:.1e}, pose {errs['int8']['pose6_rel_l2']:.1e}) ({time.time() - t:.0f} s)")
    return entries


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", action="append", help="default crocodvo-base")
    p.add_argument("--variant", action="append", help="default dvo+dpt+ad")
    p.add_argument("--res", action="append", help="WxH; default 320x256")
    p.add_argument("--workdir", default=os.path.join(peerlib.ROOT, "out", "peers"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fresh", action="store_true")
    p.add_argument("--manifest", help="default WORKDIR/manifest.json")
    args = p.parse_args(argv)
    import torch
    torch.set_num_threads(2)
    entries = []
    for config in args.config or ["crocodvo-base"]:
        for variant in args.variant or ["dvo+dpt+ad"]:
            entries += build(config, variant, args.res or ["320x256"], args.workdir, args.seed, args.fresh)
    manifest = args.manifest or os.path.join(args.workdir, "manifest.json")
    json.dump({"models": entries}, open(manifest, "w"), indent=1)
    log(f"wrote {manifest} ({len(entries)} model sets)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
