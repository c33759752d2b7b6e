"""Evaluation: median-scaled depth metrics and trajectory ATE after Sim(3) alignment.

Depth (the paper's protocol, after SC-Depth / Zhou et al.): per image, over the valid ground
truth pixels (min_depth < gt < max_depth), scale the prediction by s = median(gt) /
median(pred), clip it to [min_depth, max_depth], then AbsRel, SqRel, RMSE, RMSE-log and
delta < 1.25^{1,2,3}; each metric is averaged over the images.

Trajectory (TUM benchmark's ATE): the predicted camera positions are aligned to the ground
truth with the least-squares similarity transform (Umeyama 1991: rotation, translation and
scale), ATE = RMS of the remaining position errors. The predicted trajectory is the chain of
the model's relative poses: T_world_i = T_world_{i-1} T_{i-1,i}, T_world_0 = I.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

DEPTH_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def depth_errors(gt: np.ndarray, pred: np.ndarray) -> Dict[str, float]:
    """Metrics of one image's valid pixels (both 1-D, positive)."""
    thresh = np.maximum(gt / pred, pred / gt)
    return {
        "abs_rel": float(np.mean(np.abs(gt - pred) / gt)),
        "sq_rel": float(np.mean((gt - pred) ** 2 / gt)),
        "rmse": float(np.sqrt(np.mean((gt - pred) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25 ** 2)),
        "a3": float(np.mean(thresh < 1.25 ** 3)),
    }


def median_scaled_depth_metrics(preds: Sequence[np.ndarray], gts: Sequence[np.ndarray],
                                min_depth: float = 1e-3, max_depth: float = 10.0,
                                median_scaling: bool = True) -> Dict[str, float]:
    """Mean over images of depth_errors after per-image median scaling (module docstring).

    preds / gts: [H, W] arrays of the same size (resize the prediction to the ground truth's
    size first). Images without valid pixels are skipped; 'images' counts those used."""
    acc = {k: [] for k in DEPTH_METRICS}
    scales = []
    for pred, gt in zip(preds, gts):
        pred = np.asarray(pred, dtype=np.float64)
        gt = np.asarray(gt, dtype=np.float64)
        valid = (gt > min_depth) & (gt < max_depth) & np.isfinite(pred) & (pred > 0)
        if not valid.any():
            continue
        p, g = pred[valid], gt[valid]
        s = np.median(g) / np.median(p) if median_scaling else 1.0
        scales.append(s)
        p = np.clip(p * s, min_depth, max_depth)
        for k, v in depth_errors(g, p).items():
            acc[k].append(v)
    out = {k: float(np.mean(v)) if v else float("nan") for k, v in acc.items()}
    out["images"] = len(scales)
    out["median_scale_mean"] = float(np.mean(scales)) if scales else float("nan")
    out["median_scale_std_rel"] = float(np.std(scales) / np.mean(scales)) if scales else float("nan")
    return out


def best_constant_abs_rel(gts: Sequence[np.ndarray], min_depth: float = 1e-3,
                          max_depth: float = 10.0) -> Dict[str, float]:
    """Two constant-depth baselines: the median-scaled constant (any constant prediction
    becomes median(gt) after median scaling) and the per-image AbsRel-optimal constant (the
    1/gt-weighted median of gt). Returns their mean AbsRel over images."""
    med, opt = [], []
    for gt in gts:
        g = np.asarray(gt, dtype=np.float64)
        g = g[(g > min_depth) & (g < max_depth)]
        if g.size == 0:
            continue
        med.append(np.mean(np.abs(g - np.median(g)) / g))
        order = np.argsort(g)
        gs = g[order]
        w = 1.0 / gs
        cw = np.cumsum(w)
        c = gs[np.searchsorted(cw, 0.5 * cw[-1])]
        opt.append(np.mean(np.abs(g - c) / g))
    return {"abs_rel_median_constant": float(np.mean(med)), "abs_rel_best_constant": float(np.mean(opt))}


# ---- trajectories -----------------------------------------------------------------------------
def chain_relative_poses(rel: Sequence[np.ndarray]) -> np.ndarray:
    """[T_{0,1}, T_{1,2}, ...] (T_prev_cur) -> camera-to-world poses [N+1, 4, 4], T_world_0 = I."""
    out = [np.eye(4)]
    for T in rel:
        out.append(out[-1] @ np.asarray(T, dtype=np.float64))
    return np.stack(out)


def umeyama_sim3(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> Tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising sum |dst - (s R src + t)|^2; src, dst [N, 3]. Degenerate src
    (all points equal) gives s = 0 (the best fit is the ground truth's centroid)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = (xs ** 2).sum() / len(src)
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    if with_scale:
        s = float(np.trace(np.diag(D) @ S) / var_s) if var_s > 1e-20 else 0.0
    else:
        s = 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def ate(pred_positions: np.ndarray, gt_positions: np.ndarray, with_scale: bool = True) -> Dict[str, float]:
    """RMS / mean / max position error after Sim(3) (or SE(3)) alignment; also the scale."""
    s, R, t = umeyama_sim3(pred_positions, gt_positions, with_scale)
    aligned = (s * (R @ np.asarray(pred_positions, dtype=np.float64).T)).T + t
    err = np.linalg.norm(aligned - gt_positions, axis=1)
    return {"ate_rmse": float(np.sqrt(np.mean(err ** 2))), "ate_mean": float(err.mean()),
            "ate_max": float(err.max()), "sim3_scale": float(s)}


def rpe_translation(pred_poses: np.ndarray, gt_poses: np.ndarray) -> float:
    """Mean relative translation error between consecutive frames after one global scale
    (least squares on the step lengths) - a scale-free drift measure, metres per frame."""
    def steps(P):
        return np.stack([(np.linalg.inv(P[i]) @ P[i + 1])[:3, 3] for i in range(len(P) - 1)])
    ps, gs = steps(pred_poses), steps(gt_poses)
    s = float((ps * gs).sum() / max((ps * ps).sum(), 1e-20))
    return float(np.linalg.norm(s * ps - gs, axis=1).mean())


def constant_motion_ate(gt_poses: np.ndarray) -> float:
    """ATE RMSE of the best input-independent odometry: the sequence's own mean relative motion
    (mean axis-angle, mean translation of its consecutive ground-truth poses) repeated at every
    frame. A pose output that ignores its input can reach this, so a trained pose should beat it,
    not only the zero-motion baseline."""
    import torch
    from .geometry import matrix_to_pose6, pose6_to_matrix
    gt = np.asarray(gt_poses, dtype=np.float64)
    rel = np.stack([np.linalg.inv(gt[i]) @ gt[i + 1] for i in range(len(gt) - 1)])
    mean6 = matrix_to_pose6(torch.from_numpy(rel)).mean(0, keepdim=True)
    step = pose6_to_matrix(mean6)[0].numpy()
    pred = chain_relative_poses([step] * len(rel))
    return ate(pred[:, :3, 3], gt[:, :3, 3])["ate_rmse"]


# ---- a model on a sequence ----------------------------------------------------------------
def evaluate_sequence(model, frames_uint8: Sequence[np.ndarray], gt_depths: Optional[Sequence[np.ndarray]],
                      gt_poses: Optional[np.ndarray], min_depth: float = 1e-3, max_depth: float = 10.0,
                      baselines: bool = True, refine=None, symmetric: bool = False) -> Dict[str, float]:
    """Runs the model as a stream (crocodvo.stream.run_stream: frame 0 against itself, then
    (i, i-1) pairs) and scores its depths (median-scaled) and its chained trajectory.

    frames_uint8: [H, W, 3]; gt_depths: metres at any resolution (predictions are resized
    bilinearly to it); gt_poses: camera-to-world [N, 4, 4]. With baselines, also the
    constant-depth AbsRel and the zero-motion and constant-motion ATE. refine
    (crocodvo.pose_refine.Intrinsics at the model's resolution): the poses are the runtime's
    pose_refine output instead of the head's; symmetric: the runtime's pose_symmetric (off: the
    paper's head)."""
    from .stream import run_stream
    import torch.nn.functional as F

    was_training = model.training
    model.eval()
    outs = run_stream(model, frames_uint8, model.cfg, refine=refine, symmetric=symmetric)
    if was_training:
        model.train()
    res: Dict[str, float] = {"frames": len(outs)}
    if gt_depths is not None:
        preds = []
        for o, g in zip(outs, gt_depths):
            d = o.depth
            if tuple(d.shape[-2:]) != tuple(np.shape(g)):
                d = F.interpolate(d, size=tuple(np.shape(g)), mode="bilinear", align_corners=False)
            preds.append(d[0, 0].numpy())
        res.update(median_scaled_depth_metrics(preds, gt_depths, min_depth, max_depth))
        if baselines:
            res.update(best_constant_abs_rel(gt_depths, min_depth, max_depth))
    if gt_poses is not None and np.isfinite(gt_poses).all() and len(outs) > 2:
        rel = [o.pose[0].double().numpy() for o in outs[1:]]
        pred = chain_relative_poses(rel)
        res.update(ate(pred[:, :3, 3], gt_poses[:, :3, 3]))
        res["rpe_trans"] = rpe_translation(pred, gt_poses)
        if baselines:
            zero = np.zeros((len(gt_poses), 3))
            res["ate_rmse_zero_motion"] = ate(zero, gt_poses[:, :3, 3])["ate_rmse"]
            res["ate_rmse_constant_motion"] = constant_motion_ate(gt_poses)
        # path lengths, for the scale story
        res["gt_path_length"] = float(np.linalg.norm(np.diff(gt_poses[:, :3, 3], axis=0), axis=1).sum())
    return res


def load_eval_sequence(seq, max_frames: Optional[int] = None, stride: int = 1):
    """A FrameSequence -> (frames uint8 list, depths list or None, poses or None)."""
    from .data.common import read_rgb
    idx = list(range(0, len(seq), stride))[:max_frames]
    frames = [read_rgb(seq.rgb_files[i]) for i in idx]
    depths = None
    if seq.depth_files is not None and all(seq.depth_files[i] is not None for i in idx):
        depths = [seq.read_depth(i) for i in idx]
    poses = seq.poses[idx] if seq.poses is not None else None
    return frames, depths, poses


# ---- curves as PNG (numpy only; no matplotlib on this machine) -----------------------------
_FONT = {  # 3x5 glyphs, rows top to bottom, 3 bits each (MSB = left)
    "0": (7, 5, 5, 5, 7), "1": (2, 6, 2, 2, 7), "2": (7, 1, 7, 4, 7), "3": (7, 1, 7, 1, 7),
    "4": (5, 5, 7, 1, 1), "5": (7, 4, 7, 1, 7), "6": (7, 4, 7, 5, 7), "7": (7, 1, 1, 1, 1),
    "8": (7, 5, 7, 5, 7), "9": (7, 5, 7, 1, 7), ".": (0, 0, 0, 0, 2), "-": (0, 0, 7, 0, 0),
    "e": (0, 7, 7, 4, 7), "k": (4, 5, 6, 5, 5), " ": (0, 0, 0, 0, 0),
}


def _text(img: np.ndarray, x: int, y: int, s: str, color, scale: int = 2) -> None:
    for ch in s:
        rows = _FONT.get(ch, _FONT[" "])
        for r, bits in enumerate(rows):
            for c in range(3):
                if bits >> (2 - c) & 1:
                    y0, x0 = y + r * scale, x + c * scale
                    img[max(y0, 0):y0 + scale, max(x0, 0):x0 + scale] = color
        x += 4 * scale


def _line(img: np.ndarray, x0, y0, x1, y1, color, width: int = 1) -> None:
    n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
    xs = np.round(np.linspace(x0, x1, n)).astype(int)
    ys = np.round(np.linspace(y0, y1, n)).astype(int)
    h, w = img.shape[:2]
    for dx in range(-(width // 2), width - width // 2):
        for dy in range(-(width // 2), width - width // 2):
            ok = (xs + dx >= 0) & (xs + dx < w) & (ys + dy >= 0) & (ys + dy < h)
            img[ys[ok] + dy, xs[ok] + dx] = color


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    if abs(v) >= 1000:
        return f"{v / 1000:g}k"
    if abs(v) < 0.01:
        return f"{v:.0e}".replace("e-0", "e-")
    return f"{v:.3g}"


def plot_curves(series, width: int = 720, height: int = 400, log_y: bool = False,
                x_range=None, y_range=None) -> np.ndarray:
    """series: [(xs, ys, (r, g, b)), ...] -> uint8 RGB [height, width, 3] with axes, a grid and
    numeric tick labels (x: steps, y: values; log_y for a log10 y axis)."""
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    left, right, top, bottom = 70, 15, 15, 40
    pw, ph = width - left - right, height - top - bottom
    xs_all = np.concatenate([np.asarray(s[0], float) for s in series])
    ys_all = np.concatenate([np.asarray(s[1], float) for s in series])
    fy = (lambda v: np.log10(np.maximum(v, 1e-12))) if log_y else (lambda v: np.asarray(v, float))
    x0, x1 = x_range or (float(xs_all.min()), float(xs_all.max()))
    y0, y1 = y_range or (float(fy(ys_all).min()), float(fy(ys_all).max()))
    if y1 - y0 < 1e-12:
        y0, y1 = y0 - 0.5, y1 + 0.5
    if x1 - x0 < 1e-12:
        x1 = x0 + 1
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad

    def px(x):
        return left + (np.asarray(x, float) - x0) / (x1 - x0) * (pw - 1)

    def py(y):
        return top + (1 - (fy(y) - y0) / (y1 - y0)) * (ph - 1)

    grid, axis, label = (225, 225, 225), (60, 60, 60), (40, 40, 40)
    for k in range(6):  # x ticks
        xv = x0 + (x1 - x0) * k / 5
        X = int(round(float(px(xv))))
        _line(img, X, top, X, top + ph - 1, grid)
        _text(img, X - 10, top + ph + 8, _fmt(round(xv)), label)
    for k in range(6):  # y ticks
        yv = y0 + (y1 - y0) * k / 5
        Y = int(round(top + (1 - k / 5) * (ph - 1)))
        _line(img, left, Y, left + pw - 1, Y, grid)
        _text(img, 4, Y - 5, _fmt(10 ** yv if log_y else yv), label)
    _line(img, left, top, left, top + ph - 1, axis)
    _line(img, left, top + ph - 1, left + pw - 1, top + ph - 1, axis)
    for xs, ys, color in series:
        X, Y = px(xs), py(np.asarray(ys, float))
        for i in range(len(X) - 1):
            _line(img, X[i], Y[i], X[i + 1], Y[i + 1], color, width=2)
        if len(X) == 1:
            _line(img, X[0], Y[0], X[0], Y[0], color, width=4)
    return img
