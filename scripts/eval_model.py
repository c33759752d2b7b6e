#!/usr/bin/env -S /usr/bin/python3
"""Evaluate a CroCo-DVO training checkpoint on held-out sequences (median-scaled depth
metrics, ATE after Sim(3) alignment) against the baselines; plot training curves.

    scripts/eval_model.py --checkpoint run/checkpoint.pth --sequence DIR [DIR ...] [--dataset synthetic]
        [--max-frames 90] [--stride 1] [--untrained] [--pose-refine] [--json report.json]
    scripts/eval_model.py --plot-metrics run/metrics.jsonl --plot-dir docs/img [--prefix NAME]

With one sequence the report is that sequence's; with several it is {"sequences": [one report
each], "summary": ...}: the means over the sequences of AbsRel, of its ratio to the best constant
(and to the untrained model with --untrained), of the ATE and of zero motion's. One 90-frame
sequence is one room: between rooms the ratio to the best constant moves by 0.1 or more
(docs/TRAINING.md, "Results"). Bad input (an unreadable frame, a malformed intrinsics file, a
refused checkpoint) exits with status 2 and one line on stderr.

--untrained also evaluates the model the checkpoint's run started from (its train_config,
rebuilt with the same seed). The report always has the constant-depth baselines (the
median-scaled constant and the per-image AbsRel-optimal constant) and the zero-motion ATE.
--pose-refine adds "trained_pose_refine": the same model with the runtime's photometric pose
refinement and pose_symmetric, its defaults (crocodvo.pose_refine, the sequence's intrinsics scaled
to the model's size).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "models"))


def evaluate(checkpoint, sequence, dataset="synthetic", max_frames=None, stride=1, untrained=False,
             max_depth=None, pose_refine=False, resize_frames=False):
    import torch
    from crocodvo.checkpoint import load_training_checkpoint, model_from_training_checkpoint
    from crocodvo.data import load_sequences
    from crocodvo.eval_metrics import evaluate_sequence, load_eval_sequence
    from crocodvo.train import TrainConfig, build_model, seed_everything

    parent, name = os.path.split(os.path.normpath(sequence))
    seq = load_sequences(dataset, parent, names=[name], resize_frames=resize_frames)[0]
    frames, depths, poses = load_eval_sequence(seq, max_frames, stride)
    model = model_from_training_checkpoint(checkpoint)
    cap = max_depth or model.cfg.max_depth
    report = {"checkpoint": os.path.abspath(checkpoint), "sequence": os.path.abspath(sequence),
              "frames": len(frames), "stride": stride, "gt_max_depth": cap,
              "trained": evaluate_sequence(model, frames, depths, poses, max_depth=cap)}
    _, _, ck = load_training_checkpoint(checkpoint)
    report["step"] = ck.get("step")
    if pose_refine:
        from crocodvo.data.common import scale_intrinsics
        from crocodvo.pose_refine import Intrinsics
        K = Intrinsics(*scale_intrinsics(seq.intrinsics, (seq.width, seq.height),
                                         (model.cfg.img_width, model.cfg.img_height)))
        report["trained_pose_refine"] = evaluate_sequence(model, frames, depths, poses, max_depth=cap,
                                                          baselines=False, refine=K, symmetric=True)
    if untrained and "train_config" in ck:
        tc = TrainConfig.from_dict(ck["train_config"])
        tc.init_checkpoint = None
        seed_everything(tc.seed)
        m0, _ = build_model(tc, log=lambda *_: None)
        report["untrained"] = evaluate_sequence(m0, frames, depths, poses, max_depth=cap, baselines=False)
    t = report["trained"]
    report["baselines"] = {k: t.pop(k) for k in ("abs_rel_median_constant", "abs_rel_best_constant",
                                                  "ate_rmse_zero_motion") if k in t}
    return report


def summarize(reports):
    """Means over several sequences' reports (each as evaluate() returns it)."""
    def mean(values):
        values = list(values)
        return sum(values) / len(values)
    t = [r["trained"] for r in reports]
    b = [r["baselines"] for r in reports]
    out = {"sequences": len(reports),
           "abs_rel": mean(x["abs_rel"] for x in t),
           "abs_rel_best_constant": mean(x["abs_rel_best_constant"] for x in b),
           "abs_rel_over_best_constant": mean(x["abs_rel"] / y["abs_rel_best_constant"] for x, y in zip(t, b)),
           "ate_rmse": mean(x["ate_rmse"] for x in t),
           "ate_rmse_zero_motion": mean(y["ate_rmse_zero_motion"] for y in b)}
    if all("untrained" in r for r in reports):
        out["abs_rel_untrained"] = mean(r["untrained"]["abs_rel"] for r in reports)
        out["abs_rel_over_untrained"] = mean(x["abs_rel"] / r["untrained"]["abs_rel"] for x, r in zip(t, reports))
    if all("trained_pose_refine" in r for r in reports):
        out["ate_rmse_pose_refine"] = mean(r["trained_pose_refine"]["ate_rmse"] for r in reports)
    return out


def plot(metrics_path, out_dir, prefix="training"):
    import numpy as np
    from crocodvo import pngio
    from crocodvo.eval_metrics import plot_curves
    recs = [json.loads(l) for l in open(metrics_path) if l.strip()]
    train = [r for r in recs if r["type"] == "train"]
    evals = [r for r in recs if r["type"] == "eval"]
    os.makedirs(out_dir, exist_ok=True)
    out = []
    steps = np.array([r["step"] for r in train], float)
    red, blue, green, grey = (200, 30, 30), (30, 60, 200), (20, 150, 40), (120, 120, 120)
    if len(train):
        def smooth(v, k=5):
            v = np.asarray(v, float)
            return np.convolve(np.pad(v, (k // 2, k // 2), mode="edge"), np.ones(k) / k, mode="valid")
        img = plot_curves([(steps, [r["loss"] for r in train], (230, 170, 170)),
                           (steps, smooth([r["loss"] for r in train]), red),
                           (steps, smooth([r["photometric"] for r in train]), blue),
                           (steps, smooth([0.5 * r["geometric"] for r in train]), green)], log_y=True)
        p = os.path.join(out_dir, f"{prefix}_loss.png")
        pngio.write_rgb8(p, img)
        out.append(p)
    if evals:
        es = np.array([r["step"] for r in evals], float)
        ser = [(es, [r["abs_rel"] for r in evals], red)]
        if "abs_rel_best_constant" in evals[0]:
            ser.append((es, [evals[0]["abs_rel_best_constant"]] * len(es), grey))
        img = plot_curves(ser, height=300, y_range=(0.0, max(max(s[1]) for s in ser) * 1.05))
        p = os.path.join(out_dir, f"{prefix}_absrel.png")
        pngio.write_rgb8(p, img)
        out.append(p)
        if "ate_rmse" in evals[0]:
            ser = [(es, [r["ate_rmse"] for r in evals], blue),
                   (es, [r.get("ate_rmse_zero_motion", 0) for r in evals], grey)]
            img = plot_curves(ser, height=300, y_range=(0.0, max(max(s[1]) for s in ser) * 1.05))
            p = os.path.join(out_dir, f"{prefix}_ate.png")
            pngio.write_rgb8(p, img)
            out.append(p)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint")
    p.add_argument("--sequence", nargs="+", help="sequence folders (TUM layout for synthetic/tum/bonn)")
    p.add_argument("--dataset", default="synthetic")
    p.add_argument("--max-frames", type=int)
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--max-depth", type=float, help="ground-truth cap (default: the model's max_depth)")
    p.add_argument("--untrained", action="store_true")
    p.add_argument("--pose-refine", action="store_true", help="also the runtime's photometric pose refinement")
    p.add_argument("--json", help="write the report here")
    p.add_argument("--resize-frames", action="store_true",
                   help="accept frames of several sizes in a sequence (as scripts/train.py's)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--plot-metrics", help="metrics.jsonl of a run: write loss / AbsRel / ATE curves")
    p.add_argument("--plot-dir", default=".")
    p.add_argument("--prefix", default="training")
    a = p.parse_args(argv)
    import torch
    torch.set_num_threads(a.threads)
    if a.plot_metrics:
        for path in plot(a.plot_metrics, a.plot_dir, a.prefix):
            print(f"wrote {path}")
    if a.checkpoint:
        if not a.sequence:
            p.error("--checkpoint needs --sequence")
        from crocodvo.safe_load import UnsafeCheckpointError
        try:
            reps = [evaluate(a.checkpoint, seq, a.dataset, a.max_frames, a.stride, a.untrained, a.max_depth,
                             a.pose_refine, a.resize_frames) for seq in a.sequence]
        except (UnsafeCheckpointError, ValueError, OSError) as e:  # InputError: a bad frame or intrinsics file
            from crocodvo.errors import report
            return report("eval_model", e)
        rep = reps[0] if len(reps) == 1 else {"sequences": reps, "summary": summarize(reps)}
        text = json.dumps(rep, indent=1)
        if a.json:
            with open(a.json, "w") as f:
                f.write(text + "\n")
        print(text)
    elif not a.plot_metrics:
        p.error("nothing to do: give --checkpoint/--sequence or --plot-metrics")
    return 0


if __name__ == "__main__":
    from crocodvo.errors import run_cli
    sys.exit(run_cli("eval_model", main))
