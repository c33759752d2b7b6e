"""Photometric pose refinement: the reference of the runtime's pose_refine stage.

Not in the paper. The pose head reads the two frames' encoder tokens, pooled over patches, and
on the CPU-trained model learns the rotation but not the translation (docs/TRAINING.md, "Known
limits"). This stage takes the head's T_prev_cur as the start and
corrects it the way direct visual odometry does: Gauss-Newton on the grey-level difference
between the current frame and the previous frame warped into it through the current depth,

    r(p) = I_prev(proj(T X(p))) - I_cur(p),   X(p) = D_cur(p) K^-1 (x, y, 1),

Huber-weighted, coarse to fine over a three-level pyramid (2x2 box averages), the update applied
on the left: T <- [exp(w) R | exp(w) t + v]. The start is the candidate of lowest mean cost on
the coarsest level among the head's pose, the identity (a camera standing still) and the previous
frame's refined pose (constant velocity). Each level evaluates the cost before every step and
keeps the best pose; a step that raises the mean cost, or lowers it by less than CONVERGED of it,
ends the level. A motion that explains fewer than STILL_MARGIN of the pixels more than the
identity gives way to it (noise and objects moving before a still camera fit small motions
otherwise). The result's confidence is the share of the frame's pixels the final pose
explains: valid and with a residual within the Huber threshold. The translation is in the
depth's units, as the head's is. The C++ kernels (kernels/reference/pose_refine.cc) compute
the same steps, per pixel in double as here; their sums run in row order and they multiply by
reciprocals (the AVX2 and NEON rows, kernels/x86/avx2_pose_refine.cc and
kernels/arm/neon_pose_refine.cc, also sum in vector lanes), so the two agree to rounding
(tests/python/test_pose_refine.py: within 1e-4).

Runtime option `dvo_session_options.pose_refine` (docs/API.md); `run_stream(refine=...)` and
`scripts/eval_model.py --pose-refine` here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Optional, Tuple

import numpy as np

LEVELS = 3           # full resolution and two 2x2-averaged levels
ITERATIONS = 3       # Gauss-Newton steps per level at most (each preceded by a cost evaluation)
FINEST_ITERATIONS = 3  # on the finest level: the coarser ones do the travel
CONVERGED = 1e-3     # a step lowering the mean cost by less than this share of it ends the level
STILL_MARGIN = 0.02  # the share of the pixels a motion must explain beyond the identity's inliers
HUBER = 0.05         # grey levels in [0, 1]
DAMPING = 1e-3       # Levenberg: H + DAMPING * diag(H)
MIN_VALID = 0.25     # a level with fewer valid pixels than this share leaves the pose as it is
MIN_Z = 1e-6         # as the self-check: points this close to the previous camera are not projected

# Rec. 601 luma with the 1/255 folded in, in float32 as kernels/reference/selfcheck.cc computes it.
_LUMA = (np.float32(0.299) / np.float32(255.0), np.float32(0.587) / np.float32(255.0),
         np.float32(0.114) / np.float32(255.0))


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels at the model's resolution (pixel centres at integers)."""
    fx: float
    fy: float
    cx: float
    cy: float

    def halved(self) -> "Intrinsics":
        return Intrinsics(self.fx / 2, self.fy / 2, (self.cx + 0.5) / 2 - 0.5, (self.cy + 0.5) / 2 - 0.5)


def grey_of(frame_uint8: np.ndarray, bgr: bool = False) -> np.ndarray:
    """[H, W] float32 luma in [0, 1] of an 8-bit RGB (BGR) frame, as the runtime computes it for a
    frame already at the model's size."""
    f = frame_uint8.astype(np.float32)
    r, b = (f[..., 2], f[..., 0]) if bgr else (f[..., 0], f[..., 2])
    return _LUMA[0] * r + _LUMA[1] * f[..., 1] + _LUMA[2] * b


def downsample2(img: np.ndarray) -> np.ndarray:
    """2x2 box average, odd last row / column dropped; float32 like the runtime's pyramid."""
    h, w = img.shape[0] // 2, img.shape[1] // 2
    a = img[:2 * h, :2 * w].astype(np.float32)
    return ((a[0::2, 0::2] + a[0::2, 1::2]) + (a[1::2, 0::2] + a[1::2, 1::2])) * np.float32(0.25)


def gradients(img: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Central differences 0.5 (I[x+1] - I[x-1]), neighbours clamped at the border (float32)."""
    p = np.pad(img.astype(np.float32), 1, mode="edge")
    gx = (p[1:-1, 2:] - p[1:-1, :-2]) * np.float32(0.5)
    gy = (p[2:, 1:-1] - p[:-2, 1:-1]) * np.float32(0.5)
    return gx, gy


def _bilinear(maps, x, y):
    """Samples of each map at (x, y) (float64), pixel centres at integers; positions inside
    [0, w-1] x [0, h-1] only (the caller masks)."""
    h, w = maps[0].shape
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    ax, ay = x - x0, y - y0
    out = []
    for m in maps:
        m = m.astype(np.float64)
        top = m[y0, x0] * (1 - ax) + m[y0, x1] * ax
        bottom = m[y1, x0] * (1 - ax) + m[y1, x1] * ax
        out.append(top * (1 - ay) + bottom * ay)
    return out


def rodrigues(w: np.ndarray) -> np.ndarray:
    """[3, 3] rotation of axis-angle w (float64; the series below 1e-4 rad, as the runtime)."""
    theta = float(np.linalg.norm(w))
    a = 1.0 - theta * theta / 6.0 if theta < 1e-4 else np.sin(theta) / theta
    b = 0.5 - theta * theta / 24.0 if theta < 1e-4 else (1.0 - np.cos(theta)) / (theta * theta)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return np.eye(3) + a * k + b * (k @ k)


def normal_equations(grey_cur, grey_prev, gx, gy, depth, K: Intrinsics, T: np.ndarray):
    """At pose T ([3, 4] or [4, 4] T_prev_cur): (H [6, 6], g [6], cost sum, valid count, inlier
    count) over the current frame's pixels, the parameters (w, v) of the left update."""
    h, w = grey_cur.shape
    ys, xs = np.mgrid[0:h, 0:w]
    d = depth.astype(np.float64)
    X = np.stack([d * (xs - K.cx) / K.fx, d * (ys - K.cy) / K.fy, d], -1)
    P = X @ T[:3, :3].T + T[:3, 3]
    z = P[..., 2]
    zs = np.where(z > MIN_Z, z, 1.0)
    u = K.fx * P[..., 0] / zs + K.cx
    v = K.fy * P[..., 1] / zs + K.cy
    valid = (z > MIN_Z) & (u >= 0) & (v >= 0) & (u <= w - 1) & (v <= h - 1)
    P, u, v, zs = P[valid], u[valid], v[valid], zs[valid]
    i_prev, ix, iy = _bilinear((grey_prev, gx, gy), u, v)
    r = i_prev - grey_cur[valid].astype(np.float64)
    ar = np.abs(r)
    wgt = np.where(ar <= HUBER, 1.0, HUBER / np.maximum(ar, 1e-300))
    cost = np.where(ar <= HUBER, 0.5 * r * r, HUBER * (ar - 0.5 * HUBER))
    # dr/dP = (a, b, c); dr/dv = dr/dP; dr/dw = P x dr/dP (left update P' = P + w x P + v).
    a = ix * K.fx / zs
    b = iy * K.fy / zs
    c = -(a * P[:, 0] + b * P[:, 1]) / zs
    g = np.stack([a, b, c], 1)
    J = np.concatenate([np.cross(P, g), g], 1)
    H = (J * wgt[:, None]).T @ J
    grad = (J * (wgt * r)[:, None]).sum(0)
    return H, grad, float(cost.sum()), int(valid.sum()), int((ar <= HUBER).sum())


def _solve(H: np.ndarray, g: np.ndarray) -> Optional[np.ndarray]:
    A = H + DAMPING * np.diag(np.diag(H))
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        return None
    return -np.linalg.solve(L.T, np.linalg.solve(L, g))


class Refined(NamedTuple):
    T: np.ndarray       # T_prev_cur [4, 4], float64
    confidence: float   # the share of the frame's pixels the pose explains; 0 when no level ran


def refine_pose(grey_cur: np.ndarray, grey_prev: np.ndarray, depth_cur: np.ndarray, T_init: np.ndarray,
                K: Intrinsics, T_velocity: Optional[np.ndarray] = None, levels: int = LEVELS,
                converged: float = CONVERGED, other_starts: bool = True,
                finest_iterations: int = FINEST_ITERATIONS) -> Refined:
    """T_prev_cur refined from the best of T_init (the head's), the identity and T_velocity (the
    previous frame's refined pose, when there is one); grey [H, W] in [0, 1], depth [H, W] > 0, K
    at that resolution. levels, converged, other_starts, finest_iterations: the runtime's by
    default (the trainer's E-step keeps two levels of three steps from its prior alone)."""
    pyramid = [(np.asarray(grey_cur, np.float32), np.asarray(grey_prev, np.float32),
                np.asarray(depth_cur, np.float32), K)]
    for _ in range(levels - 1):
        gc, gp, d, k = pyramid[-1]
        if gc.shape[0] < 4 or gc.shape[1] < 4:
            break
        pyramid.append((downsample2(gc), downsample2(gp), downsample2(d), k.halved()))
    coarse_to_fine = [(gc, gp, *gradients(gp), d, k) for gc, gp, d, k in reversed(pyramid)]
    starts = [T_init]
    if other_starts:
        starts += [np.eye(4)] + ([T_velocity] if T_velocity is not None else [])
    T = _best_start(coarse_to_fine[0], starts)
    confidence, inliers, finest = 0.0, None, None
    for i, level in enumerate(coarse_to_fine):
        iterations = finest_iterations if i == len(coarse_to_fine) - 1 else ITERATIONS
        T, level_inliers = _refine_level(*level, T, converged, iterations)
        if level_inliers is not None:
            inliers, finest = level_inliers, level
            confidence = inliers / level[0].size
    if other_starts and finest is not None:
        # A camera standing still: a motion must explain STILL_MARGIN of the pixels more than the
        # identity (on the finest level that ran), or it is noise and objects moving in front of
        # the camera.
        _, _, _, n, still_inliers = normal_equations(*finest, np.eye(4))
        size = finest[0].size
        if n >= MIN_VALID * size and still_inliers + STILL_MARGIN * size >= inliers:
            T, confidence = np.eye(4), still_inliers / size
    return Refined(T, confidence)


def _best_start(level, candidates) -> np.ndarray:
    """The candidate of lowest mean cost on the level (the first of equals; one seeing too few
    pixels never wins)."""
    gc, gp, gx, gy, d, k = level
    best, best_cost = np.array(candidates[0], dtype=np.float64).reshape(4, 4), np.inf
    for c in candidates:
        c = np.array(c, dtype=np.float64).reshape(4, 4)
        _, _, cost, n, _ = normal_equations(gc, gp, gx, gy, d, k, c)
        if n >= MIN_VALID * gc.size and cost / n < best_cost:
            best, best_cost = c, cost / n
    return best


def _refine_level(gc, gp, gx, gy, d, k, T, converged_share: float, iterations: int):
    """At most `iterations` Gauss-Newton steps on one level from T: (the pose of lowest mean
    cost, its inlier count or None when the level saw too few pixels)."""
    T = T.copy()
    best_T, best_cost, best_inliers = T.copy(), np.inf, None
    for it in range(iterations + 1):
        H, g, cost, n, inliers = normal_equations(gc, gp, gx, gy, d, k, T)
        if n < MIN_VALID * gc.size:
            break
        mean = cost / n
        if mean > best_cost:
            break
        converged = best_cost - mean < converged_share * best_cost
        best_T, best_cost, best_inliers = T.copy(), mean, inliers
        if converged or it == iterations:
            break
        step = _solve(H, g)
        if step is None:
            break
        R = rodrigues(step[:3])
        T = T.copy()
        T[:3, :3] = R @ T[:3, :3]
        T[:3, 3] = R @ T[:3, 3] + step[3:]
    return best_T, best_inliers


def grey_of_tensor(images) -> np.ndarray:
    """[B, H, W] float32 luma of [B, 3, H, W] RGB tensors in [0, 1] (the trainer's images)."""
    x = images.detach().cpu().numpy().astype(np.float32)
    return (np.float32(0.299) * x[:, 0] + np.float32(0.587) * x[:, 1]) + np.float32(0.114) * x[:, 2]


def refine_prior_poses(cur, prev, depth_cur, K, T_prior):
    """The trainer's online E-step (TrainConfig.pose_refine_start; docs/TRAINING.md): each pair's
    prior T_prev_cur [B, 4, 4] refined on the network's current depth [B, 1, H, W] (detached)
    between the images cur / prev [B, 3, H, W] in [0, 1] with K [B, 3, 3], then given back the
    prior's translation length: the prior keeps the scale (the refinement's length drifts with the
    depth's scale as the two co-adapt), the refinement gives the rotation and the direction."""
    import torch
    g_cur, g_prev = grey_of_tensor(cur), grey_of_tensor(prev)
    d = depth_cur.detach().cpu().numpy()[:, 0].astype(np.float32)
    out = []
    for b in range(len(T_prior)):
        k = K[b].detach().cpu().double().numpy()
        T0 = T_prior[b].detach().cpu().double().numpy()
        T = refine_pose(g_cur[b], g_prev[b], d[b], T0, Intrinsics(k[0, 0], k[1, 1], k[0, 2], k[1, 2]),
                        levels=2, converged=0.0, other_starts=False, finest_iterations=ITERATIONS).T
        n0, n1 = np.linalg.norm(T0[:3, 3]), np.linalg.norm(T[:3, 3])
        if n1 > 0:
            T[:3, 3] *= n0 / n1
        out.append(torch.from_numpy(T).to(T_prior.dtype))
    return torch.stack(out).to(T_prior.device)
