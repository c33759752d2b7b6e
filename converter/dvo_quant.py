"""int8 / fp16 conversion helpers of dvo_convert: weight quantisation, activation calibration,
and a PyTorch emulation of the runtime's int8 / fp16 layers for the per-layer error report.

Weights (docs/QUANTIZATION.md):
  int8  symmetric per output channel: s_j = max_i |w_ji| / 127 (1 for an all-zero row),
        q_ji = clamp(round_half_even(w_ji / s_j), -127, 127)          (never -128)
  fp16  IEEE half, round to nearest even (numpy's float32 -> float16)

Activations of an int8 layer, as the kernels quantise them (kernels/reference/quant.cc,
quantize_row_s8), per row (token, patch or pixel):
  dynamic  s_a = max |x| / 127 (1 for a zero row), q = clamp(round(x * (127 / max|x|)), -127, 127)
  static   s_a = input_scale (calibrated), q = clamp(round(x * (1 / s_a)), -127, 127)
  y_j = float(sum_i q_i q_ji) * (s_a * s_j) + b_j

Calibration (--calibrate DIR): the float PyTorch model runs the frames as a stream (every frame
encoded once, decoded against the previous one, as the runtime does); a forward hook on every
int8 layer collects |x| of its input; input_scale = P(|x|, percentile) / 127 over all frames
(percentile 100 = the maximum). The report then re-runs the frames with each quantised layer
emulated and gives, per layer, the relative L2 error of its output against the float layer on the
same input (isolated: the layer's own quantisation error), and end to end (every layer emulated at
once) the depth AbsRel and the relative-pose rotation / translation-direction differences.
"""
from __future__ import annotations

import copy
import math
import os
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np


def _torch():
    import torch
    return torch


# ---- weights ------------------------------------------------------------------------------

def quantize_weight_rows(w2d: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """[n][k] float32 -> (q int8 [n][k], scales float32 [n]); |w - s q| <= s / 2 per element."""
    w = np.asarray(w2d, dtype=np.float32)
    amax = np.abs(w).max(axis=1) if w.size else np.zeros(w.shape[0], np.float32)
    scales = np.where(amax > 0, amax / np.float32(127.0), np.float32(1.0)).astype(np.float32)
    q = np.rint(w.astype(np.float64) / scales.astype(np.float64)[:, None])
    return np.clip(q, -127, 127).astype(np.int8), scales


def to_fp16(a: np.ndarray, name: str) -> np.ndarray:
    h = np.asarray(a, dtype=np.float32).astype(np.float16)
    if not np.all(np.isfinite(h)):
        bad = float(np.abs(np.asarray(a, dtype=np.float32)).max())
        raise ValueError(f"tensor {name!r} has |w| up to {bad:g}, beyond fp16's 65504: keep it fp32 (--layer-precision)")
    return h


# ---- frames -------------------------------------------------------------------------------

def load_frames(folder: str, limit: int) -> Tuple[List[np.ndarray], List[str]]:
    """uint8 [H, W, 3] frames from the image files of a folder (PNG, JPEG, PPM/PGM, BMP, TIFF:
    crocodvo.images, grey replicated to RGB), in file-name order (a video's frames: consecutive
    pairs feed the decoder). A bad file raises a ValueError that names it."""
    from crocodvo.images import is_image_name, read_rgb
    if not os.path.isdir(folder):
        raise ValueError(f"--calibrate {folder}: not a folder")
    names = sorted(f for f in os.listdir(folder) if is_image_name(f))
    if not names:
        raise ValueError(f"--calibrate {folder}: no frames (.png .jpg .ppm .pgm .bmp .tif) in it")
    names = names[:limit] if limit > 0 else names
    frames = [read_rgb(os.path.join(folder, n)) for n in names]
    return frames, names


# ---- emulation of the runtime's layers ----------------------------------------------------

def _rows_of(kind: str, x, module):
    """The rows (tokens / patches / pixels) an int8 layer quantises, as [R, K] float32, and a
    function turning [R, N] results back into the module's output layout."""
    torch = _torch()
    if kind == "linear":
        lead = x.shape[:-1]
        return x.reshape(-1, x.shape[-1]), lambda y: y.reshape(*lead, y.shape[-1])
    if kind == "conv1x1":
        b, c, h, w = x.shape
        return x.permute(0, 2, 3, 1).reshape(-1, c), lambda y: y.reshape(b, h, w, -1).permute(0, 3, 1, 2).contiguous()
    if kind == "patch":  # kernel = stride = p, no padding: a Linear over each patch
        p = module.kernel_size[0]
        b, c, h, w = x.shape
        cols = torch.nn.functional.unfold(x, kernel_size=p, stride=p)   # [B, C*p*p, N] in (c, ky, kx) order
        rows = cols.transpose(1, 2).reshape(-1, c * p * p)
        gh, gw = h // p, w // p
        return rows, lambda y: y.reshape(b, gh, gw, -1).permute(0, 3, 1, 2).contiguous()
    if kind == "conv":  # a k x k convolution quantises its whole input map with one scale: one row per image
        return x.reshape(x.shape[0], -1), None
    raise ValueError(kind)


def _weight_rows(kind: str, w):
    """Module weight -> [N, K] in the same column order as _rows_of's rows."""
    return w.reshape(w.shape[0], -1)


def quantize_activations(x2d, static_scale: float):
    """quantize_row_s8 on every row: (q as float32 in [-127, 127], per-row scale [R])."""
    torch = _torch()
    x = x2d.to(torch.float32)
    if static_scale > 0:
        s = torch.tensor(static_scale, dtype=torch.float32)
        sa = s.expand(x.shape[0])
        inv = (torch.tensor(1.0, dtype=torch.float32) / s).expand(x.shape[0])
    else:
        amax = x.abs().amax(dim=1)
        pos = amax > 0
        one = torch.ones_like(amax)
        sa = torch.where(pos, amax / 127.0, one)
        inv = torch.where(pos, 127.0 / torch.where(pos, amax, one), one)
    q = torch.clamp(torch.round(x * inv[:, None]), -127.0, 127.0)
    return q, sa


def emulate_int8(kind: str, module, x, q_w, s_w, static_scale: float):
    """The runtime's int8 layer on x: exact integer dot products (float64 holds them exactly)."""
    torch = _torch()
    if kind == "conv":
        return _emulate_int8_conv(module, x, q_w, s_w, static_scale)
    rows, back = _rows_of(kind, x, module)
    q, sa = quantize_activations(rows, static_scale)
    acc = q.to(torch.float64) @ q_w.to(torch.float64).t()
    y = acc.to(torch.float32) * (sa[:, None] * s_w[None, :])
    if module.bias is not None:
        y = y + module.bias.detach().to(torch.float32)[None, :]
    return back(y)


def _emulate_int8_conv(module, x, q_w, s_w, static_scale: float):
    """The runtime's int8 k x k convolution (linear.h, ConvIo): the input map quantised per tensor,
    exact integer sums over the taps, float(acc) * (s_in * s_w) + bias."""
    torch = _torch()
    q, sa = quantize_activations(x.reshape(x.shape[0], -1), static_scale)
    w = q_w.to(torch.float64).reshape(module.weight.shape)
    acc = torch.nn.functional.conv2d(q.reshape(x.shape).to(torch.float64), w, None, module.stride, module.padding)
    y = acc.to(torch.float32) * (sa[:, None, None, None] * s_w[None, :, None, None])
    if module.bias is not None:
        y = y + module.bias.detach().to(torch.float32)[None, :, None, None]
    return y


# ---- calibration and report ---------------------------------------------------------------

class _Layer:
    def __init__(self, name: str, kind: str, module, precision: str, stage: str):
        self.name, self.kind, self.module, self.precision, self.stage = name, kind, module, precision, stage
        self.q_w = self.s_w = None
        self.count = 0          # |x| values seen
        self.top: List[Any] = []  # per frame: the largest |x| values (enough for the percentile)
        self.amax = 0.0
        self.input_scale = 0.0
        self.err2 = 0.0
        self.ref2 = 0.0
        self.clipped = 0


def _pose_angles(Tq: np.ndarray, Tf: np.ndarray) -> Tuple[float, float]:
    """(rotation difference, translation-direction difference) in degrees."""
    R = Tq[:3, :3] @ Tf[:3, :3].T
    # atan2(sin, cos) of the rotation angle: acos of the trace alone loses small angles to rounding
    # (float32 poses give ~0.02 deg of noise for identical rotations).
    sin = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    cos = 0.5 * (np.trace(R) - 1.0)
    rot = math.degrees(math.atan2(sin, cos))
    tq, tf = Tq[:3, 3], Tf[:3, 3]
    nq, nf = np.linalg.norm(tq), np.linalg.norm(tf)
    if nq == 0 or nf == 0:
        return rot, 0.0 if nq == nf else 180.0
    d = max(-1.0, min(1.0, float(np.dot(tq, tf) / (nq * nf))))
    return rot, math.degrees(math.acos(d))


def _run_stream(model, frames, cfg):
    torch = _torch()
    from crocodvo.stream import run_stream
    with torch.no_grad():
        outs = run_stream(model, frames, cfg)
    return [(o.depth[0, 0].double().numpy(), o.pose[0].double().numpy()) for o in outs]


def compare_streams(a, b) -> Dict[str, Any]:
    """End-to-end differences of stream b against stream a (per frame pair)."""
    absrel, rot, trans = [], [], []
    for i, ((da, Ta), (db, Tb)) in enumerate(zip(a, b)):
        absrel.append(float(np.mean(np.abs(db - da) / np.abs(da))))
        if i > 0:
            r, t = _pose_angles(Tb, Ta)
            rot.append(r)
            trans.append(t)
    return {"frames": len(a), "depth_absrel_mean": float(np.mean(absrel)), "depth_absrel_max": float(np.max(absrel)),
            "rotation_deg_max": float(max(rot)) if rot else 0.0, "rotation_deg_mean": float(np.mean(rot)) if rot else 0.0,
            "translation_dir_deg_max": float(max(trans)) if trans else 0.0,
            "translation_dir_deg_mean": float(np.mean(trans)) if trans else 0.0}


def calibrate_and_report(model, cfg, frames: Sequence[np.ndarray], layers: Dict[str, Tuple[str, str, str]],
                         percentile: float, static: bool) -> Dict[str, Any]:
    """layers: module name -> (kind, precision "int8"|"fp16", stage) for every quantised layer.

    Returns {"input_scales": {module: scale} (static only), "layers": [...], "end_to_end": {...}}.
    """
    torch = _torch()
    model = model.eval()
    mods = dict(model.named_modules())
    L: Dict[str, _Layer] = {}
    for name, (kind, prec, stage) in layers.items():
        lay = _Layer(name, kind, mods[name], prec, stage)
        w = lay.module.weight.detach().to(torch.float32)
        if prec == "int8":
            q, s = quantize_weight_rows(_weight_rows(kind, w).numpy())
            lay.q_w = torch.from_numpy(q.astype(np.float32))
            lay.s_w = torch.from_numpy(s)
        L[name] = lay
    int8 = [l for l in L.values() if l.precision == "int8"]

    # 1. statistics of |x| at every int8 layer's input over the float stream
    total = {}
    handles = []

    def stats_hook(lay):
        def hook(mod, inp, out):
            rows, _ = _rows_of(lay.kind, inp[0].detach(), mod)
            a = rows.abs().reshape(-1)
            lay.count += a.numel()
            lay.amax = max(lay.amax, float(a.max()) if a.numel() else 0.0)
            keep = min(a.numel(), lay.keep)
            if keep > 0:
                lay.top.append(torch.topk(a, keep).values)
        return hook

    if int8:
        # One pass to count the values per layer (the percentile needs the total), then keep enough
        # of the largest values per frame to read the percentile of the union exactly.
        def count_hook(lay):
            def hook(mod, inp, out):
                rows, _ = _rows_of(lay.kind, inp[0].detach(), mod)
                total[lay.name] = total.get(lay.name, 0) + rows.numel()
            return hook
        handles = [l.module.register_forward_hook(count_hook(l)) for l in int8]
        float_out = _run_stream(model, frames, cfg)
        for h in handles:
            h.remove()
        for l in int8:
            l.keep = int(math.ceil(total.get(l.name, 0) * (1.0 - percentile / 100.0))) + 1
        handles = [l.module.register_forward_hook(stats_hook(l)) for l in int8]
        _run_stream(model, frames, cfg)
        for h in handles:
            h.remove()
        for l in int8:
            if l.count == 0:
                l.input_scale = 0.0
                continue
            vals = torch.sort(torch.cat(l.top), descending=True).values
            # numpy's "higher" percentile: the smallest value with at least (100 - p)% above or equal
            rank = int(math.floor((l.count - 1) * (1.0 - percentile / 100.0)))
            thr = float(vals[min(rank, vals.numel() - 1)]) if percentile < 100.0 else l.amax
            l.input_scale = float(np.float32(thr / 127.0)) if thr > 0 else 1.0
            l.top = []
    else:
        float_out = _run_stream(model, frames, cfg)

    # 2. isolated per-layer error on the float stream's inputs
    def err_hook(lay):
        def hook(mod, inp, out):
            x = inp[0].detach()
            ref = out.detach().to(torch.float64)
            if lay.precision == "int8":
                s = lay.input_scale if static else 0.0
                y = emulate_int8(lay.kind, mod, x, lay.q_w, lay.s_w, s).to(torch.float64)
                if static and s > 0:
                    rows, _ = _rows_of(lay.kind, x, mod)
                    lay.clipped += int((rows.abs() > 127.5 * s).sum())
            else:
                w16 = mod.weight.detach().half().float()
                y = _forward_with_weight(mod, x, w16).to(torch.float64)
            lay.err2 += float(((y - ref) ** 2).sum())
            lay.ref2 += float((ref ** 2).sum())
        return hook

    handles = [l.module.register_forward_hook(err_hook(l)) for l in L.values()]
    _run_stream(model, frames, cfg)
    for h in handles:
        h.remove()

    # 3. end to end: every quantised layer emulated at once
    qmodel = emulated_model(model, {n: (l.kind, l.precision, l.input_scale if static else 0.0) for n, l in L.items()})
    quant_out = _run_stream(qmodel, frames, cfg)

    rows = []
    for l in L.values():
        rows.append({"name": l.name, "stage": l.stage, "kind": l.kind, "precision": l.precision,
                     "input_scale": l.input_scale if (static and l.precision == "int8") else 0.0,
                     "input_absmax": l.amax if l.precision == "int8" else None,
                     "clip_fraction": (l.clipped / l.count) if (static and l.count) else 0.0,
                     "rel_error": math.sqrt(l.err2 / l.ref2) if l.ref2 > 0 else 0.0})
    return {"activations": "static" if static else "dynamic", "percentile": percentile, "frames": len(frames),
            "input_scales": {l.name: l.input_scale for l in int8} if static else {},
            "layers": rows, "end_to_end": compare_streams(float_out, quant_out)}


def _forward_with_weight(mod, x, w):
    torch = _torch()
    F = torch.nn.functional
    if isinstance(mod, torch.nn.Linear):
        return F.linear(x, w, mod.bias)
    return F.conv2d(x, w, mod.bias, mod.stride, mod.padding, mod.dilation, mod.groups)


def emulated_model(model, layers: Dict[str, Tuple[str, str, float]]):
    """A copy of model whose quantised layers compute as the runtime's: int8 layers through
    emulate_int8 (static scale or 0 = dynamic), fp16 layers with half-rounded weights."""
    torch = _torch()
    m = copy.deepcopy(model).eval()
    mods = dict(m.named_modules())
    for name, (kind, prec, scale) in layers.items():
        mod = mods[name]
        if prec == "fp16":
            with torch.no_grad():
                mod.weight.copy_(mod.weight.half().float())
            continue
        q, s = quantize_weight_rows(_weight_rows(kind, mod.weight.detach().to(torch.float32)).numpy())
        q_w, s_w = torch.from_numpy(q.astype(np.float32)), torch.from_numpy(s)

        def fwd(x, _mod=mod, _kind=kind, _q=q_w, _s=s_w, _scale=scale):
            return emulate_int8(_kind, _mod, x, _q, _s, _scale)
        mod.forward = fwd
    return m


def format_report(rep: Dict[str, Any], limit: int = 0) -> str:
    """The report as text: worst layers first, then the end-to-end figures."""
    lines = [f"dvo_convert: quantisation report ({rep['activations']} activations"
             + (f", input scales at the {rep['percentile']:g}th percentile of |x|" if rep["activations"] == "static" else "")
             + f", {rep['frames']} frames)"]
    rows = sorted(rep["layers"], key=lambda r: -r["rel_error"])
    if limit > 0:
        rows = rows[:limit]
    w = max([len(r["name"]) for r in rows] + [5])
    lines.append(f"  {'layer':{w}s}  {'stage':11s} {'prec':5s} {'rel err':>9s} {'in scale':>10s} {'max|x|':>9s} {'clip':>7s}")
    for r in rows:
        sc = f"{r['input_scale']:.4g}" if r["input_scale"] else "-"
        mx = f"{r['input_absmax']:.4g}" if r["input_absmax"] is not None else "-"
        cl = f"{100 * r['clip_fraction']:.3f}%" if r["input_scale"] else "-"
        lines.append(f"  {r['name']:{w}s}  {r['stage']:11s} {r['precision']:5s} {r['rel_error']:9.2e} {sc:>10s} {mx:>9s} {cl:>7s}")
    e = rep["end_to_end"]
    lines.append(f"  end to end (all layers emulated, vs float): depth AbsRel mean {e['depth_absrel_mean']:.2e} "
                 f"max {e['depth_absrel_max']:.2e}; rotation max {e['rotation_deg_max']:.4f} deg; "
                 f"translation direction max {e['translation_dir_deg_max']:.3f} deg")
    return "\n".join(lines)


# ---- automatic mixed precision ------------------------------------------------------------

def _macs_per_stream(model, frames, cfg, names: Sequence[str], kinds: Mapping[str, str]) -> Dict[str, float]:
    """Multiply-adds of each layer over the stream (rows x K x N per call), from forward hooks."""
    mods = dict(model.named_modules())
    macs = {n: 0.0 for n in names}
    handles = []

    def hook(name):
        def h(mod, inp, out):
            if kinds[name] == "conv":  # every output element: in_c x kh x kw multiply-adds
                macs[name] += float(out.numel()) * mod.weight[0].numel()
                return
            rows, _ = _rows_of(kinds[name], inp[0].detach(), mod)
            macs[name] += float(rows.shape[0]) * rows.shape[1] * mod.weight.shape[0]
        return h
    for n in names:
        handles.append(mods[n].register_forward_hook(hook(n)))
    _run_stream(model, frames, cfg)
    for h in handles:
        h.remove()
    return macs


def _within(e: Mapping[str, float], budget: Mapping[str, float], margin: float = 1.0) -> bool:
    return (e["depth_absrel_mean"] <= margin * budget["depth_absrel"]
            and e["rotation_deg_max"] <= margin * budget["rotation_deg"]
            and e["translation_dir_deg_max"] <= margin * budget["translation_dir_deg"])


def auto_precision(model, cfg, frames: Sequence[np.ndarray], layers: Dict[str, Tuple[str, str, str]],
                   input_scales: Mapping[str, float], budget: Mapping[str, float], log=None) -> Dict[str, Any]:
    """Moves int8 layers to fp16 until the emulated end-to-end error meets `budget`
    ({"depth_absrel", "rotation_deg", "translation_dir_deg"}), keeping as many int8 multiply-adds
    as possible.

    Each int8 layer's own effect is measured by emulating it alone (every other layer float);
    the effects add roughly in quadrature, so layers are moved in order of squared effect per
    multiply-add (the most harmful per unit of int8 work first) until the predicted total is
    within 80% of the budget, then the whole mix is emulated and layers keep moving, one at a
    time, until it is within the budget. Returns {"fp16": [moved layers], "single": {layer:
    effect}, "end_to_end": {...}, "int8_mac_fraction": ...}.
    """
    int8 = [n for n, v in layers.items() if v[1] == "int8"]
    kinds = {n: v[0] for n, v in layers.items()}
    ref = _run_stream(model, frames, cfg)
    macs = _macs_per_stream(model, frames, cfg, int8, kinds)
    single = {}
    for n in int8:
        q = emulated_model(model, {n: (kinds[n], "int8", float(input_scales.get(n, 0.0)))})
        e = compare_streams(ref, _run_stream(q, frames, cfg))
        # one scalar per layer: its largest share of any of the three budgets
        single[n] = max(e["depth_absrel_mean"] / budget["depth_absrel"], e["rotation_deg_max"] / budget["rotation_deg"],
                        e["translation_dir_deg_max"] / budget["translation_dir_deg"])
    order = sorted(int8, key=lambda n: -(single[n] ** 2) / max(macs[n], 1.0))
    moved: List[str] = []
    remaining = sum(single[n] ** 2 for n in int8)
    for n in order:
        if math.sqrt(remaining) <= 0.8:
            break
        moved.append(n)
        remaining -= single[n] ** 2

    def mix(moved_set):
        spec = {}
        for n, (kind, prec, _) in layers.items():
            p = "fp16" if (prec == "int8" and n in moved_set) else prec
            spec[n] = (kind, p, float(input_scales.get(n, 0.0)) if p == "int8" else 0.0)
        return compare_streams(ref, _run_stream(emulated_model(model, spec), frames, cfg))

    e = mix(set(moved))
    rest = [n for n in order if n not in moved]
    while not _within(e, budget) and rest:
        moved.append(rest.pop(0))
        e = mix(set(moved))
        if log:
            print(f"dvo_convert: auto precision: {len(moved)} layers fp16, depth AbsRel {e['depth_absrel_mean']:.2e}",
                  file=log)
    total = sum(macs.values())
    kept = sum(macs[n] for n in int8 if n not in moved)
    return {"fp16": moved, "single": single, "end_to_end": e, "within_budget": _within(e, budget),
            "int8_mac_fraction": kept / total if total else 0.0}
