"""Independent NumPy reference of dvo_eval's metrics (docs/EVALUATION.md).

Written from the definitions, not from tools/metrics.cc: it reads what `dvo_eval --dump DIR`
wrote (the per-frame predictions at the ground truth's resolution before scaling, the ground
truth depth it used, the relative poses exactly as the runtime returned them, meta.json naming the
ground-truth trajectory file and the settings) and recomputes

  depth:    per image, valid = crop & (min < gt < max) & finite(pred) & (pred > 0); scale =
            median(gt) / median(pred); pred = clip(pred * scale, min, max); AbsRel, SqRel, RMSE,
            RMSE log, delta < 1.25^k; averaged over images
  odometry: the trajectory chained from the relative poses, associated with the ground truth by
            timestamp (TUM's associate.py rule) or index; both anchored at their first frame; ATE
            after the Umeyama Sim(3) fit; RPE (delta 1) with the estimate's translation scaled by
            the Sim(3) scale; ground-plane (x-z) translation and yaw errors after a least-squares
            scale fit (no rotation: both start at the identity)

    python3 tests/python/eval_reference.py DUMP_DIR        # prints the metrics as JSON
"""
from __future__ import annotations

import json
import math
import os
import sys
from typing import Dict, List, Optional, Tuple

import numpy as np

DEPTH_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


# ---- depth ------------------------------------------------------------------------------------
def crop_box(crop: str, w: int, h: int) -> Tuple[int, int, int, int]:
    """(y0, y1, x0, x1) of the evaluation crop."""
    if crop == "none":
        return 0, h, 0, w
    if crop == "garg":  # Garg et al., as Monodepth2 applies it to the KITTI Eigen split
        return int(0.40810811 * h), int(0.99189189 * h), int(0.03594771 * w), int(0.96405229 * w)
    if crop == "eigen":
        return int(0.3324324 * h), int(0.91351351 * h), int(0.0359477 * w), int(0.96405229 * w)
    if crop == "nyu":  # rows 45:471, cols 41:601 of 640x480
        return 45 * h // 480, 471 * h // 480, 41 * w // 640, 601 * w // 640
    raise ValueError(f"unknown crop {crop}")


def depth_metrics(pred: np.ndarray, gt: np.ndarray, min_depth: float, max_depth: float, crop: str,
                  median_scaling: bool = True) -> Optional[Dict[str, float]]:
    h, w = gt.shape
    gt = gt.astype(np.float64)
    pred = pred.astype(np.float64)
    y0, y1, x0, x1 = crop_box(crop, w, h)
    inside = np.zeros((h, w), dtype=bool)
    inside[max(0, y0):min(h, y1), max(0, x0):min(w, x1)] = True
    valid = inside & (gt > min_depth) & (gt < max_depth) & np.isfinite(pred) & (pred > 0)
    if not valid.any():
        return None
    g, p = gt[valid], pred[valid]
    scale = float(np.median(g) / np.median(p)) if median_scaling else 1.0
    p = np.clip(p * scale, min_depth, max_depth)
    ratio = np.maximum(g / p, p / g)
    return {
        "abs_rel": float(np.mean(np.abs(g - p) / g)),
        "sq_rel": float(np.mean((g - p) ** 2 / g)),
        "rmse": float(np.sqrt(np.mean((g - p) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25 ** 2)),
        "a3": float(np.mean(ratio < 1.25 ** 3)),
        "scale": scale,
        "valid_pixels": int(valid.sum()),
    }


# ---- trajectories -------------------------------------------------------------------------------
def quat_to_matrix(t, q) -> np.ndarray:
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = t
    return m


def read_trajectory(path: str) -> Tuple[np.ndarray, List[np.ndarray], str]:
    """TUM ('t tx ty tz qx qy qz qw') or KITTI (12 numbers: [R|t]) camera-to-world poses."""
    stamps, poses, fmt = [], [], None
    with open(path) as f:
        for line in f:
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            v = [float(x) for x in s.split()]
            if fmt is None:
                fmt = {8: "tum", 12: "kitti"}[len(v)]
            if fmt == "tum":
                stamps.append(v[0])
                poses.append(quat_to_matrix(v[1:4], v[4:8]))
            else:
                m = np.eye(4)
                m[:3, :] = np.array(v).reshape(3, 4)
                stamps.append(float(len(poses)))
                poses.append(m)
    return np.array(stamps), poses, fmt


def associate(a, b, max_dt: float) -> List[int]:
    """TUM associate.py: candidates |a_i - b_j| < max_dt taken by increasing difference."""
    cands = sorted((abs(x - y), i, j) for i, x in enumerate(a) for j, y in enumerate(b) if abs(x - y) < max_dt)
    match = [-1] * len(a)
    used = set()
    for _, i, j in cands:
        if match[i] < 0 and j not in used:
            match[i] = j
            used.add(j)
    return match


def umeyama(src: np.ndarray, dst: np.ndarray):
    """s, R, t minimising sum |dst - (s R src + t)|^2 (Umeyama 1991)."""
    n = src.shape[0]
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    var = float((a ** 2).sum() / n)
    if var < 1e-24:
        return 0.0, np.eye(3), mu_d
    cov = b.T @ a / n
    U, D, Vt = np.linalg.svd(cov)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2] = -1
    R = U @ np.diag(S) @ Vt
    s = float((D * S).sum() / var)
    return s, R, mu_d - s * R @ mu_s


def rot_angle(R: np.ndarray) -> float:
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return math.atan2(float(np.linalg.norm(axis)), float(np.trace(R) - 1.0))


def inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def odometry_metrics(est: List[np.ndarray], gt: List[np.ndarray]) -> Dict[str, float]:
    e0, g0 = inv(est[0]), inv(gt[0])
    est = [e0 @ e for e in est]
    gt = [g0 @ g for g in gt]
    pe = np.array([e[:3, 3] for e in est])
    pg = np.array([g[:3, 3] for g in gt])
    s, R, t = umeyama(pe, pg)
    err = np.linalg.norm((s * (R @ pe.T)).T + t - pg, axis=1)
    trans, rot = [], []
    for i in range(len(est) - 1):
        de = inv(est[i]) @ est[i + 1]
        de[:3, 3] *= s
        dg = inv(gt[i]) @ gt[i + 1]
        E = inv(dg) @ de
        trans.append(np.linalg.norm(E[:3, 3]))
        rot.append(math.degrees(rot_angle(E[:3, :3])))
    trans, rot = np.array(trans), np.array(rot)
    den = float((pe ** 2).sum())
    sg = float((pe * pg).sum() / den) if den > 0 else 0.0
    xz = np.hypot(sg * pe[:, 0] - pg[:, 0], sg * pe[:, 2] - pg[:, 2])
    yaw_e = np.array([math.atan2(e[0, 2], e[2, 2]) for e in est])
    yaw_g = np.array([math.atan2(g[0, 2], g[2, 2]) for g in gt])
    dyaw = (np.degrees(yaw_e - yaw_g) + 180.0) % 360.0 - 180.0
    return {
        "poses": len(est), "pairs": len(est) - 1, "scale": s,
        "ate_rmse": float(np.sqrt(np.mean(err ** 2))), "ate_mean": float(err.mean()),
        "ate_median": float(np.median(err)),
        "rpe_trans_rmse": float(np.sqrt(np.mean(trans ** 2))), "rpe_trans_mean": float(trans.mean()),
        "rpe_rot_rmse_deg": float(np.sqrt(np.mean(rot ** 2))), "rpe_rot_mean_deg": float(rot.mean()),
        "ground_scale": sg, "ground_trans_mean": float(xz.mean()),
        "ground_rot_mean_deg": float(np.abs(dyaw).mean()),
    }


# ---- a dump -------------------------------------------------------------------------------------
def read_relative_poses(path: str):
    idx, stamps, rel = [], [], []
    with open(path) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            v = line.split()
            idx.append(int(v[0]))
            stamps.append(float(v[1]))
            rel.append(np.array([np.float32(x) for x in v[2:18]], dtype=np.float64).reshape(4, 4))
    return idx, stamps, rel


def evaluate_dump(dump: str) -> Dict:
    with open(os.path.join(dump, "meta.json")) as f:
        meta = json.load(f)
    out: Dict = {"per_frame": {}}
    per_image = []
    for fr in meta["depth_frames"]:
        pred = np.load(os.path.join(dump, fr["pred"]))
        gt = np.load(os.path.join(dump, fr["gt"]))
        m = depth_metrics(pred, gt, meta["min_depth"], meta["max_depth"], meta["crop"], meta["median_scaling"])
        if m is not None:
            per_image.append(m)
            out["per_frame"][fr["index"]] = m
    out["depth"] = {"images": len(per_image)}
    if per_image:
        for k in DEPTH_KEYS:
            out["depth"][k] = float(np.mean([m[k] for m in per_image]))
        out["depth"]["median_scale_mean"] = float(np.mean([m["scale"] for m in per_image]))

    out["odometry"] = None
    if meta["groundtruth"] and meta["mode"] == "stream":
        idx, stamps, rel = read_relative_poses(os.path.join(dump, "relative_poses.txt"))
        traj = [np.eye(4)]
        for r in rel[1:]:
            traj.append(traj[-1] @ r)
        gt_stamps, gt_poses, fmt = read_trajectory(meta["groundtruth"])
        if meta["association"] == "timestamp":
            match = associate(stamps, gt_stamps, meta["max_dt"])
        else:
            match = list(range(len(stamps)))
        est = [traj[i] for i, j in enumerate(match) if j >= 0]
        gt = [gt_poses[j] for j in match if j >= 0]
        if len(est) >= 2:
            out["odometry"] = odometry_metrics(est, gt)
    return out


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__)
        sys.exit(2)
    res = evaluate_dump(sys.argv[1])
    res["per_frame"] = {str(k): v for k, v in res["per_frame"].items()}
    print(json.dumps(res, indent=2))
