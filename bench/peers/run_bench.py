#!/usr/bin/env -S /usr/bin/python3
"""Runs dvo_bench, ONNX Runtime and PyTorch on the same models in the same run, alternating between
them, and prints a markdown table of latencies and ratios (bench/peers/run.sh calls this).

    run_bench.py --manifest out/peers/manifest.json --dvo-bench build/bench/dvo_bench
                 [--rounds 3] [--iters 1] [--warmup 1] [--threads 2] [--kernels NAME]
                 [--out out/peers/results] [--no-torch] [--no-ort-int8]

Per model set of the manifest (config, variant, resolution) every runtime is a long-lived worker
process (dvo_bench --serve, run_ort.js, run_torch.py): each loads its model and warms up, one at a
time, then idles. Round r asks every worker in turn for ITERS timed iterations, the order rotated
by one each round, so slow phases of a shared machine hit every runtime; a peak probe (dvo_bench's
"peak" command) runs once per round too and shows what the machine gave. All workers are
restricted to the same THREADS CPUs.

Rows: dvo stream (one frame: the product) at fp32 and, when dvo_convert makes them, fp16, int8
and int8-dpt (the DPT head int8 too; --dvo-precisions restricts them); dvo pair (reset + two
frames) at fp32; ONNX Runtime on the pair graph (fp32, int8 MatMul weights, int8 MatMul and Conv
weights) and in stream form (encoder and decoder graphs, the previous frame's tokens kept: fp32,
int8 MatMul weights); PyTorch fp32 on the pair model. A pair-model runtime pays one pair per new frame of a
stream; ONNX Runtime streaming, like the runtime, one encoder pass.
"""
from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import peerlib  # noqa: E402

NA = "n/a (not supported by this build)"
COMMAND_TIMEOUT_S = 3600


def percentile(v, q):
    v = sorted(v)
    if not v:
        return float("nan")
    pos = q / 100 * (len(v) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (v[hi] - v[lo]) * (pos - lo)


class Worker:
    """One runtime in a child process speaking the JSON-lines protocol."""

    def __init__(self, key, label, cmd, cpus, gflop, precision, timed):
        self.key, self.label, self.cmd, self.cpus = key, label, cmd, cpus
        self.gflop, self.precision, self.timed = gflop, precision, timed
        self.proc = None
        self.ready = None
        self.samples = []
        self.stages = {}
        self.memory = {}
        self.error = None

    def start(self):
        cpus = self.cpus

        def restrict():
            if cpus:
                os.sched_setaffinity(0, cpus)

        # stderr to a file: a chatty library cannot fill a pipe and block the worker.
        self.log = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                     text=True, bufsize=1, preexec_fn=restrict)
        self.ready = self._read("ready")
        if self.ready:
            self.memory = self.ready.get("memory", {})

    def _read(self, event):
        while True:
            r, _, _ = select.select([self.proc.stdout], [], [], COMMAND_TIMEOUT_S)
            line = self.proc.stdout.readline() if r else ""
            if not line:
                if r:
                    self.proc.wait()
                    self.log.seek(0)
                    err = self.log.read() or f"exited with {self.proc.returncode}"
                else:
                    err = "timed out"
                self.error = " ".join(err.split())[-400:]
                self.stop()
                return None
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue  # a stray print of a library
            if msg.get("event") == "error":
                self.error = msg.get("message")
                return None
            if msg.get("event") == event:
                return msg

    def command(self, text, event):
        if self.proc is None or self.error:
            return None
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()
        return self._read(event)

    def run(self, n):
        msg = self.command(f"run {n}", "samples")
        if msg:
            s = msg["samples"]
            self.samples += s["latency_ms"]
            for k, v in s.get("stages_ms", {}).items():
                self.stages.setdefault(k, []).extend(v)
            self.memory = msg.get("memory", self.memory)

    def stop(self):
        if self.proc and self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
                self.proc.wait(timeout=30)
            except (BrokenPipeError, subprocess.TimeoutExpired, OSError):
                self.proc.kill()
                self.proc.wait()


def flops(dvo_bench, model):
    r = subprocess.run([dvo_bench, "--model", model, "--flops-only"], capture_output=True, text=True, check=True)
    return json.loads(r.stdout)


def workers_for(entry, args, cpus, fl):
    w, h = entry["width"], entry["height"]
    res = f"{w}x{h}"
    frame = fl["flop_breakdown"]["stream_frame"]["total"] / 1e9
    pair_peer = fl["flop_breakdown"]["peer_pair"]["total"] / 1e9
    common = ["--threads", str(args.threads), "--warmup", str(args.warmup)]
    out, skipped = [], []
    for prec in ("fp32", "fp16", "int8", "int8-dpt"):
        if prec not in entry["dvo"]:
            continue
        d = entry["dvo"][prec]
        # pair mode at fp32 only: the like-for-like cost of encoding both frames; precisions
        # compare in the stream rows.
        for mode in ("stream", "pair") if prec == "fp32" else ("stream",):
            label = f"dvo_bench {mode}"
            if d["status"] != "ok":
                skipped.append({"label": label, "precision": prec, "status": NA, "message": d.get("message", "")})
                continue
            if prec not in args.dvo_precisions:
                skipped.append({"label": label, "precision": prec, "status": "not run (--dvo-precisions)",
                                "message": ""})
                continue
            # --paper-pose: one pose-head pass, as the peers' graphs compute (the runtime's default
            # two-way head adds one more; docs/PERFORMANCE.md).
            cmd = [args.dvo_bench, "--model", d["path"], "--serve", "--mode", mode, "--no-peak", "--paper-pose"] + common
            if args.kernels:
                cmd += ["--kernels", args.kernels]
            timed = "1 frame (push_frame)" if mode == "stream" else "1 pair (reset + 2 frames)"
            out.append(Worker(f"dvo-{prec}-{mode}", label, cmd, cpus, frame if mode == "stream" else 2 * frame,
                              prec, timed))
    node = [os.environ.get("NODE", "node"), os.path.join(peerlib.HERE, "run_ort.js")]
    # ONNX Runtime: the pair graph (fp32; int8 MatMul weights; int8 MatMul and Conv weights) and the
    # stream form (encoder graph + decoder graph, the previous frame's tokens kept: fp32, int8).
    ort_rows = [("fp32", "ort-fp32", "fp32", "pair"), ("int8", "ort-int8", "int8 (MatMul weights)", "pair"),
                ("int8_convs", "ort-int8-convs", "int8 (MatMul and Conv weights)", "pair"),
                ("stream_fp32", "ort-stream-fp32", "fp32", "stream"),
                ("stream_int8", "ort-stream-int8", "int8 (MatMul weights)", "stream")]
    for key, wkey, precision, form in ort_rows:
        if "int8" in key and args.no_ort_int8:
            continue
        o = entry["onnx"].get(key)
        if o is None:
            skipped.append({"label": "ONNX Runtime 1.30", "precision": precision,
                            "status": "not made (make_models.py makes it)", "message": ""})
            continue
        graph = ["--model", o["path"]] if form == "pair" else ["--encoder", o["path"][0], "--decoder", o["path"][1]]
        out.append(Worker(wkey, "ONNX Runtime 1.30" + (" streaming" if form == "stream" else ""),
                          node + graph + ["--res", res] + common, cpus, pair_peer if form == "pair" else frame,
                          precision, "1 pair (2 frames encoded)" if form == "pair" else
                          "1 frame (encoder + decoder graphs)"))
    if not args.no_torch:
        out.append(Worker("torch-fp32", "PyTorch", [sys.executable, os.path.join(peerlib.HERE, "run_torch.py"),
                                                    entry["checkpoint"], "--res", res] + common, cpus,
                          pair_peer, "fp32", "1 pair (2 frames encoded)"))
    return out, skipped


def bench_entry(entry, args, cpus):
    fl = flops(args.dvo_bench, entry["dvo"]["fp32"]["path"])
    workers, skipped = workers_for(entry, args, cpus, fl)
    t0 = time.time()
    for wk in workers:  # one at a time: a load never overlaps another's timing
        wk.start()
        status = "ready" if wk.ready else f"FAILED: {wk.error}"
        print(f"run_bench: {entry['res']} {wk.key}: {status}", flush=True)
    probe = next((wk for wk in workers if wk.key == "dvo-fp32-stream" and wk.ready), None)
    peaks = []
    live = [wk for wk in workers if wk.ready]
    for r in range(args.rounds):
        order = live[r % len(live):] + live[:r % len(live)] if live else []
        if probe:
            pk = probe.command("peak", "peak")
            if pk:
                peaks.append(pk)
        for wk in order:
            time.sleep(args.pause)  # let the previous runtime's spinning threads go to sleep
            wk.run(args.iters)
        print(f"run_bench: {entry['res']} round {r + 1}/{args.rounds} done "
              f"({time.time() - t0:.0f} s, load {open('/proc/loadavg').read().split()[0]})", flush=True)
    for wk in workers:
        wk.stop()
    return {"entry": entry, "flops": fl, "workers": workers, "skipped": skipped, "peaks": peaks,
            "seconds": time.time() - t0}


def fmt(v, nd=1):
    return "-" if v is None or v != v else f"{v:.{nd}f}"


def fmt_gflop(v):
    return f"{v:.1f}" if v >= 10 else f"{v:.3g}"


def table(result, args):
    e, fl, peaks = result["entry"], result["flops"], result["peaks"]
    m = fl["model"]
    fp32_peak = statistics.median([p["fp32_gflops"] for p in peaks]) if peaks else None
    ort = next((wk for wk in result["workers"] if wk.key == "ort-fp32" and wk.samples), None)
    ort_med = statistics.median(ort.samples) if ort else None
    ort_s = next((wk for wk in result["workers"] if wk.key == "ort-stream-fp32" and wk.samples), None)
    ort_s_med = statistics.median(ort_s.samples) if ort_s else None
    lines = []
    lines.append(f"### {e['config']} {e['variant']} {e['res']}: ViT enc {m['enc_dim']}x{m['enc_depth']}, "
                 f"dec {m['dec_dim']}x{m['dec_depth']}, {'DPT' if m['dpt'] else 'linear'} head, "
                 f"{(m['height'] // 16) * (m['width'] // 16)} tokens")
    lines.append("")
    lines.append(f"{args.threads} threads, {args.rounds} rounds x {args.iters} iteration(s) per runtime, interleaved; "
                 f"{args.warmup} warm-up each. GFLOP: stream frame {fmt_gflop(fl['flop_breakdown']['stream_frame']['total'] / 1e9)}, "
                 f"pair-model pair {fmt_gflop(fl['flop_breakdown']['peer_pair']['total'] / 1e9)}.")
    checks = []
    for prec in ("fp32", "int8", "int8_convs", "stream_fp32", "stream_int8"):
        c = e["onnx"].get(prec, {}).get("check")
        if c:
            checks.append(f"{prec} depth {c['depth_rel_l2']:.1e}, pose6 {c['pose6_rel_l2']:.1e}")
    if checks:
        lines.append(f"ONNX Runtime against PyTorch on one pair (relative L2): {'; '.join(checks)}.")
    if peaks:
        lines.append(f"Peak probe per round (2 threads): fp32 {', '.join(fmt(p['fp32_gflops'], 0) for p in peaks)} "
                     f"GFLOP/s ({peaks[0]['fp32_isa']}), int8 {', '.join(fmt(p['int8_gops'], 0) for p in peaks)} GOP/s "
                     f"({peaks[0]['int8_isa']}); load average {', '.join(p['loadavg'].split()[0] for p in peaks)}.")
    lines.append("")
    lines.append("| runtime | precision | timed | median ms | p10 ms | p90 ms | GFLOP | GFLOP/s | % fp32 peak | "
                 "x ORT fp32 pair | x ORT fp32 stream | VmHWM MiB |")
    lines.append("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for wk in result["workers"]:
        if not wk.samples:
            lines.append(f"| {wk.label} | {wk.precision} | {wk.timed} | failed: {wk.error} | | | | | | | | |")
            continue
        med = statistics.median(wk.samples)
        rate = wk.gflop / (med / 1e3)
        pct = 100 * rate / fp32_peak if fp32_peak else None
        ratio = med / ort_med if ort_med else None
        ratio_s = med / ort_s_med if ort_s_med else None
        hwm = wk.memory.get("vm_hwm_kib")
        lines.append(f"| {wk.label} | {wk.precision} | {wk.timed} | {fmt(med)} | {fmt(percentile(wk.samples, 10))} | "
                     f"{fmt(percentile(wk.samples, 90))} | {fmt_gflop(wk.gflop)} | {fmt(rate)} | {fmt(pct)} | "
                     f"{fmt(ratio, 2)} | {fmt(ratio_s, 2)} | {fmt(hwm / 1024 if hwm else None, 0)} |")
    for s in result["skipped"]:
        lines.append(f"| {s['label']} | {s['precision']} | | {s['status']} | | | | | | | | |")
    dvo = [wk for wk in result["workers"] if wk.key.startswith("dvo-") and wk.samples]
    if dvo:
        lines.append("")
        lines.append("dvo_bench stages, median ms (GFLOP/s) of one timed iteration:")
        lines.append("")
        keys = [("preprocess", "preprocess"), ("encoder", "patch embed + encoder"), ("decoder", "decoder"),
                ("depth_head", "depth head"), ("pose_head", "pose head")]
        g = {k: v / 1e9 for k, v in fl["flop_breakdown"]["stream_frame"].items()}
        stage_gflop = {"preprocess": 0, "encoder": g["patch_embed"] + g["encoder"],
                       "decoder": g["decoder_embed"] + g["decoder"], "depth_head": g["depth_head"],
                       "pose_head": g["pose_head"]}
        lines.append("| dvo_bench | " + " | ".join(n for _, n in keys) + " |")
        lines.append("|---|" + "---:|" * len(keys))
        for wk in dvo:
            mult = 2 if wk.key.endswith("pair") else 1
            cells = []
            for k, _ in keys:
                v = wk.stages.get(k, [])
                med = statistics.median(v) if v else None
                gf = stage_gflop[k] * mult
                cells.append(fmt(med) + (f" ({gf / (med / 1e3):.1f})" if med and gf else ""))
            lines.append(f"| {wk.precision} {wk.key.rsplit('-', 1)[1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--manifest", required=True)
    p.add_argument("--dvo-bench", required=True)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--iters", type=int, default=1)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--kernels", help="DVO_KERNELS for dvo_bench (default: the runtime's choice)")
    p.add_argument("--pause", type=float, default=0.3, help="seconds between runtimes")
    p.add_argument("--dvo-precisions", default="fp32,fp16,int8,int8-dpt",
                   help="dvo precisions to time when their .dvo exists (comma list)")
    p.add_argument("--no-torch", action="store_true")
    p.add_argument("--no-ort-int8", action="store_true")
    p.add_argument("--out", help="write OUT.md and OUT.json")
    args = p.parse_args(argv)
    args.dvo_precisions = [x.strip() for x in args.dvo_precisions.split(",") if x.strip()]
    allowed = sorted(os.sched_getaffinity(0))
    cpus = allowed[:args.threads]
    entries = json.load(open(args.manifest))["models"]
    t0 = time.time()
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
    started = time.strftime('%Y-%m-%d %H:%M')
    results = []
    for e in entries:
        results.append(bench_entry(e, args, cpus))
        head = [f"## Peer comparison: {started}, {cpu}, CPUs {cpus} of {len(allowed)}", "",
                f"Wall time {time.time() - t0:.0f} s for {len(results)} of {len(entries)} model set(s).", ""]
        md = "\n".join(head) + "\n" + "\n\n".join(table(r, args) for r in results) + "\n"
        if args.out:  # after every model set: a long run that stops keeps what it measured
            with open(args.out + ".md", "w") as f:
                f.write(md)
    print(md)
    if args.out:
        data = [{"entry": r["entry"], "flops": r["flops"], "peaks": r["peaks"], "seconds": r["seconds"],
                 "skipped": r["skipped"],
                 "workers": [{"key": w.key, "label": w.label, "precision": w.precision, "timed": w.timed,
                              "gflop": w.gflop, "samples_ms": w.samples, "stages_ms": w.stages,
                              "memory": w.memory, "error": w.error, "ready": w.ready} for w in r["workers"]]}
                for r in results]
        with open(args.out + ".json", "w") as f:
            json.dump({"cpus": cpus, "threads": args.threads, "rounds": args.rounds, "iters": args.iters,
                       "results": data}, f, indent=1)
    failed = [w.key for r in results for w in r["workers"] if not w.samples]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
