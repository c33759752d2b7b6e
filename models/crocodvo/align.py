"""Pose bootstrap for training: direct photometric alignment of consecutive frames.

Not in the paper. On the small CPU recipe the pose network does not learn from the photometric
loss alone (docs/TRAINING.md, "What we tried"), while a free 6-vector per
pair, optimised directly on the same loss with a constant depth, does recover the motion. So
training can start from such poses (a *pose prior*):

1. `align_pairs`: for every pair of consecutive frames, a 6-vector (axis-angle, translation) is
   optimised with Adam on the two-direction photometric loss (L1 + SSIM, no mask, no other
   term) with both depths set to one constant, on images downsampled to a small size and blurred
   coarse to fine. No ground truth is used: this is classical direct visual odometry.
   Optionally (`long_stride`), pairs several frames apart are aligned again with a free depth
   grid per image, and a pose graph (`refine_with_long_pairs`) gives the consecutive poses their
   translation directions: the constant depth bends the translation (docs/TRAINING.md).
   Those long pairs can also be aligned with a trained model's depth (`depth_model`): one
   expectation-maximisation round, for the views of one large plane where free depth is ambiguous.
2. `PosePrior`: those poses, keyed by (sequence name, frame, frame + 1); a pair k frames apart
   gets the product of its k consecutive poses. `merge_priors` joins the priors of disjoint
   rooms (rooms added to a training set later). `forward_camera_prior` removes the sideways
   drift the bas-relief ambiguity leaves in every room's poses, for a camera that on average
   looks where it goes.
3. The trainer (TrainConfig.pose_prior) warps with the prior pose instead of the network's for
   its first pose_prior_steps steps, so the depth learns from a motion that is roughly right,
   and regresses the network's pose onto the prior (`pose_prior_loss`), so the pose head
   learns the motion the photometric gradient alone did not teach it.

The constant depth fixes the prior's translation scale (the monocular scale is free anyway);
the trainer should start the depth near it (TrainConfig.depth_init).
"""
from __future__ import annotations

import math
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from .geometry import matrix_to_axis_angle, matrix_to_pose6, pose6_to_matrix
from .losses import gaussian_blur, photometric_error
from .safe_load import load_checkpoint
from .warp import inverse_warp

PRIOR_FORMAT = "crocodvo-pose-prior-v1"


def _photometric_per_pair(img_tgt, img_src, depth_tgt, depth_src, T_src_tgt, K) -> torch.Tensor:
    """[B] mean L_p (L1 + SSIM, no mask) over each pair's valid pixels."""
    w = inverse_warp(img_src, depth_src, depth_tgt, T_src_tgt, K)
    lp = photometric_error(img_tgt, w.image)
    return (lp * w.valid).sum((1, 2, 3)) / w.valid.sum((1, 2, 3)).clamp_min(1.0)


def _log_depth_map(log_depth: torch.Tensor, base, size) -> torch.Tensor:
    """A free depth grid [B, 1, gh, gw] (log metres) as a depth map at size (h, w) times `base` (a
    constant or maps [B, 1, h, w]), each grid's mean pinned to 0: the grid shapes the scene, the
    base keeps the scale."""
    centred = log_depth - log_depth.mean((1, 2, 3), keepdim=True)
    return base * torch.exp(F.interpolate(centred, size=size, mode="bilinear", align_corners=True))


def _pair_scaled(d_cur: torch.Tensor, d_prev: torch.Tensor, depth: float):
    """Both maps [B, 1, h, w] times one factor per pair that sets the pair's mean log depth to
    log(depth): a given depth shapes the scene, the constant keeps the prior's scale."""
    for d in (d_cur, d_prev):
        if not (torch.isfinite(d).all() and (d > 0).all()):
            raise ValueError("depth_maps must be finite and positive")
    mean_log = 0.5 * (d_cur.log().mean((1, 2, 3), keepdim=True) + d_prev.log().mean((1, 2, 3), keepdim=True))
    f = float(depth) * torch.exp(-mean_log)
    return d_cur * f, d_prev * f


def _grid_smoothness(log_depth: torch.Tensor) -> torch.Tensor:
    """[B] mean absolute difference of neighbouring grid cells."""
    return ((log_depth[..., 1:, :] - log_depth[..., :-1, :]).abs().mean((1, 2, 3))
            + (log_depth[..., :, 1:] - log_depth[..., :, :-1]).abs().mean((1, 2, 3)))


def align_pairs(cur: torch.Tensor, prev: torch.Tensor, K: torch.Tensor, depth: float,
                iters: int = 60, lr: float = 3e-3, blur_sigma: float = 2.0,
                init: Optional[torch.Tensor] = None, depth_cell: int = 0,
                depth_lr: float = 5e-2, smoothness: float = 0.005,
                depth_maps: Optional[Tuple[torch.Tensor, torch.Tensor]] = None) -> torch.Tensor:
    """T_prev_cur [B, 4, 4] for each pair (images [B, 3, H, W] in [0, 1], K [B, 3, 3] at this
    size): both directions of the photometric loss, the reverse pose the exact inverse, the blur
    falling linearly from blur_sigma to 0 over the first 80 % of the iterations (70 % with free
    depth). Each pair's loss is its own (summed, not pooled), so a pair's pose does not depend on
    the batch. init [B, 4, 4] starts from given poses instead of no motion.

    depth_cell 0: both depths are the constant `depth`. depth_cell c > 0: each image also gets a
    free depth on a grid of c x c pixel cells (bilinear between cell centres, mean log depth
    pinned to log(depth), `smoothness` x the grid's neighbour differences), optimised with the
    pose. A constant depth biases the translation towards explaining the scene's real depth
    layout (docs/TRAINING.md, "What we tried"); with free depth only the flow's
    direction constrains it, which needs a baseline long enough for parallax (several frames).

    depth_maps (d_cur, d_prev) [B, 1, H, W]: given depths (a trained model's) instead of the
    constant, both rescaled by one factor per pair to the mean log depth log(depth); with
    depth_cell > 0 the free grid multiplies them."""
    b, _, h, w = cur.shape
    start = torch.zeros(b, 6, dtype=cur.dtype) if init is None else matrix_to_pose6(init.to(cur.dtype))
    pose6 = start.clone().requires_grad_(True)
    groups = [{"params": [pose6], "lr": lr}]
    if depth_cell > 0:
        grid = (max(1, h // depth_cell), max(1, w // depth_cell))
        log_cur = torch.zeros(b, 1, *grid, dtype=cur.dtype, requires_grad=True)
        log_prev = torch.zeros(b, 1, *grid, dtype=cur.dtype, requires_grad=True)
        groups.append({"params": [log_cur, log_prev], "lr": depth_lr})
    opt = torch.optim.Adam(groups)
    if depth_maps is None:
        base_cur = base_prev = torch.full((b, 1, h, w), float(depth), dtype=cur.dtype)
    else:
        base_cur, base_prev = _pair_scaled(depth_maps[0].to(cur.dtype), depth_maps[1].to(cur.dtype), depth)
    fade = 0.7 if depth_cell > 0 else 0.8
    for it in range(iters):
        sigma = max(0.0, blur_sigma * (1.0 - it / (fade * iters)))
        T = pose6_to_matrix(pose6)
        ic, ip = gaussian_blur(cur, sigma), gaussian_blur(prev, sigma)
        if depth_cell > 0:
            d_cur, d_prev = _log_depth_map(log_cur, base_cur, (h, w)), _log_depth_map(log_prev, base_prev, (h, w))
            reg = smoothness * (_grid_smoothness(log_cur) + _grid_smoothness(log_prev))
        else:
            d_cur, d_prev, reg = base_cur, base_prev, 0.0
        per_pair = 0.5 * (_photometric_per_pair(ic, ip, d_cur, d_prev, T, K)
                          + _photometric_per_pair(ip, ic, d_prev, d_cur, torch.linalg.inv(T), K))
        loss = (per_pair + reg).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return pose6_to_matrix(pose6.detach())


def _chordal(R: torch.Tensor) -> torch.Tensor:
    """[B] ||R - I||_F: about sqrt(2) x the rotation angle for small angles, smooth at 0."""
    return (R - torch.eye(3, dtype=R.dtype)).flatten(1).norm(dim=1)


def refine_with_long_pairs(steps: torch.Tensor, long_T: torch.Tensor, stride: int,
                           rot_sigma: float = 0.0035, dir_sigma: float = 0.05, length_sigma: float = 0.3,
                           step_dir_sigma: float = 0.35, accel_sigma: float = 0.15,
                           iters: int = 400) -> torch.Tensor:
    """Consecutive poses [N-1, 4, 4] of one sequence, corrected by the long pairs' motion.

    A pose graph over the frames' poses: every consecutive pair keeps its rotation (sigma
    rot_sigma, chordal) and its translation length (relative sigma length_sigma) from `steps`;
    every pair (i, i + stride) of `long_T` [N - stride, 4, 4] contributes its rotation and its
    translation direction (sigma dir_sigma, unit-vector difference) but not its length, whose
    scale is that pair's own. The long pairs fix the direction over L frames, not how it is shared
    among the L steps, so two weak terms keep the steps smooth: each step's own direction (sigma
    step_dir_sigma, about 20 deg: it is biased) and a constant velocity (the change between
    consecutive steps' translations, sigma accel_sigma x the mean step length). Adam on the squared
    normalised residuals, from the chained steps."""
    steps = steps.double()
    n = len(steps) + 1
    if len(long_T) != n - stride:
        raise ValueError(f"{len(long_T)} long pairs for {n} frames at stride {stride} (expected {n - stride})")
    # The unknowns are the steps themselves (not the frames' world poses): a correction of one
    # step's direction is then one small change, not a shift of every later frame.
    step6 = matrix_to_pose6(steps).clone().requires_grad_(True)
    opt = torch.optim.Adam([step6], lr=1e-3)
    long_T = long_T.double()
    i_long = torch.arange(0, n - stride)
    step_len = steps[:, :3, 3].norm(dim=1)
    length_scale = step_len.mean().clamp_min(1e-9)
    unit_long = long_T[:, :3, 3] / long_T[:, :3, 3].norm(dim=1, keepdim=True).clamp_min(1e-12)
    unit_step = steps[:, :3, 3] / step_len[:, None].clamp_min(1e-12)

    def world(rel):
        out = [torch.eye(4, dtype=torch.float64)]
        for T in rel:
            out.append(out[-1] @ T)
        return torch.stack(out)

    for it in range(iters):
        for g in opt.param_groups:
            g["lr"] = 1e-3 if it < iters // 2 else 1e-4
        rel1 = pose6_to_matrix(step6)
        Tw = world(rel1)
        rel_long = torch.linalg.inv(Tw[i_long]) @ Tw[i_long + stride]
        r_rot1 = _chordal(steps[:, :3, :3].transpose(1, 2) @ rel1[:, :3, :3]) / rot_sigma
        r_len = (rel1[:, :3, 3].norm(dim=1) - step_len) / (length_sigma * length_scale)
        r_rot_long = _chordal(long_T[:, :3, :3].transpose(1, 2) @ rel_long[:, :3, :3]) / rot_sigma
        t_long = rel_long[:, :3, 3]
        r_dir = (t_long / t_long.norm(dim=1, keepdim=True).clamp_min(1e-12) - unit_long).norm(dim=1) / dir_sigma
        t1 = rel1[:, :3, 3]
        r_step_dir = (t1 / t1.norm(dim=1, keepdim=True).clamp_min(1e-12) - unit_step).norm(dim=1) / step_dir_sigma
        r_accel = (t1[1:] - t1[:-1]).norm(dim=1) / (accel_sigma * length_scale)
        loss = (r_rot1.square().sum() + r_len.square().sum() + r_rot_long.square().sum() + r_dir.square().sum()
                + r_step_dir.square().sum() + r_accel.square().sum())
        opt.zero_grad()
        loss.backward()
        opt.step()
    return pose6_to_matrix(step6.detach()).float()


def _align_dataset(ds, depth: float, iters: int, batch: int, log, init=None, depth_maps=None, **kw) -> torch.Tensor:
    poses: List[torch.Tensor] = []
    for k in range(0, len(ds), batch):
        items = [ds[i] for i in range(k, min(k + batch, len(ds)))]
        stack = {key: torch.stack([it[key] for it in items]) for key in ("cur", "prev", "K")}
        start = None if init is None else init[k:k + len(items)]
        maps = None if depth_maps is None else (depth_maps[0][k:k + len(items)], depth_maps[1][k:k + len(items)])
        poses.append(align_pairs(stack["cur"], stack["prev"], stack["K"], depth, iters, init=start,
                                 depth_maps=maps, **kw))
        log(f"aligned {min(k + batch, len(ds))}/{len(ds)} pairs")
    return torch.cat(poses) if poses else torch.zeros(0, 4, 4)


def model_depth_maps(model, seq, width: int, height: int, batch: int = 16) -> torch.Tensor:
    """[N, 1, height, width] the model's depth of every frame of `seq` (each frame with its previous
    one as the pair, frame 0 with frame 1, a one-frame sequence with itself), computed at the model's
    size from the same [0, 1] frames and normalisation the trainer uses, and area-resized."""
    from .data.common import PairDataset
    cfg = model.cfg
    frames_ds = PairDataset([seq], cfg.img_width, cfg.img_height, [1])
    frames = torch.stack([frames_ds.frame(0, i) for i in range(len(seq))])
    prevs = torch.cat([frames[1:2], frames[:-1]]) if len(seq) > 1 else frames
    mean, std = torch.tensor(cfg.mean).view(1, 3, 1, 1), torch.tensor(cfg.std).view(1, 3, 1, 1)
    with torch.no_grad():
        depth = torch.cat([model((frames[k:k + batch] - mean) / std, (prevs[k:k + batch] - mean) / std).depth
                           for k in range(0, len(seq), batch)])
    return F.interpolate(depth, size=(height, width), mode="area")


def align_sequences(sequences, width: int = 80, height: int = 64, depth: float = 3.0, iters: int = 60,
                    batch: int = 64, log: Callable[[str], None] = print, long_stride: int = 0,
                    long_iters: int = 200, depth_cell: int = 4, steps_from: Optional[Dict] = None,
                    depth_model=None) -> Dict:
    """align_pairs over every consecutive pair of every sequence; returns the prior's content
    (what PosePrior(content) reads and scripts/align_pairs.py saves).

    long_stride L > 0 then aligns every pair (i, i + L) with free depth (depth_cell), starting
    from the chained consecutive poses, and corrects the consecutive poses with them
    (refine_with_long_pairs): the consecutive translations' directions come from the long pairs.
    steps_from: a prior's content whose direct consecutive poses are reused instead of aligned
    again (its size, depth and iterations must match); the long pairs then start from its
    (possibly already corrected) consecutive poses.

    depth_model: a CroCoDVO whose depth (model_depth_maps, each pair rescaled to the constant's
    mean log depth) replaces the constant under the long pairs' free grid (depth_cell 0: the
    model's depth as it is). With a model trained on a first prior this is one
    expectation-maximisation round: a depth that knows the rooms' layout keeps a plane-dominated
    view from trading the translation for the plane's tilt (docs/TRAINING.md)."""
    from .data.common import PairDataset
    if depth_model is not None and long_stride <= 0:
        raise ValueError("depth_model aligns the long pairs: it needs long_stride > 0")
    ds = PairDataset(sequences, width, height, [1])
    names = [s.name for s in sequences]
    keys = [(names[si], i, j) for si, i, j in ds.pairs]
    if steps_from is not None:
        got = (list(steps_from["size"]), float(steps_from["depth"]), int(steps_from["iters"]))
        if got != ([width, height], float(depth), iters):
            raise ValueError(f"steps_from was aligned at size/depth/iters {got}, not {([width, height], float(depth), iters)}")
        def from_table(poses):
            table = {(str(n), int(i)): T for (n, i, _), T in zip(steps_from["keys"], poses)}
            missing = [k for k in keys if (k[0], k[1]) not in table]
            if missing:
                raise KeyError(f"steps_from has no pose for {missing[0][0]} frames {missing[0][1]}->{missing[0][2]}")
            return torch.stack([table[(n, i)] for n, i, _ in keys]) if keys else torch.zeros(0, 4, 4)

        steps = from_table(steps_from.get("T_prev_cur_direct", steps_from["T_prev_cur"]))
        start_steps = from_table(steps_from["T_prev_cur"])
    else:
        steps = start_steps = _align_dataset(ds, depth, iters, batch, log)
    content = {"format": PRIOR_FORMAT, "depth": float(depth), "size": [width, height], "iters": iters,
               "keys": keys, "T_prev_cur": steps}
    if long_stride > 0:
        chained = PosePrior(dict(content, T_prev_cur=start_steps))
        long_ds = PairDataset(sequences, width, height, [long_stride])
        init = torch.stack([chained.lookup(names[si], i, j) for si, i, j in long_ds.pairs]) if len(long_ds) else None
        maps = None
        if depth_model is not None and len(long_ds):
            per_seq = [model_depth_maps(depth_model, seq, width, height) for seq in sequences]
            maps = (torch.stack([per_seq[si][j] for si, _, j in long_ds.pairs]),
                    torch.stack([per_seq[si][i] for si, i, _ in long_ds.pairs]))
        long_T = _align_dataset(long_ds, depth, long_iters, batch, log, init=init, depth_cell=depth_cell,
                                blur_sigma=1.5, lr=1e-3, depth_maps=maps)
        refined = steps.clone()
        for si in range(len(sequences)):
            rows = [k for k, (s, _, _) in enumerate(ds.pairs) if s == si]
            rows_long = [k for k, (s, _, _) in enumerate(long_ds.pairs) if s == si]
            if rows and rows_long:
                refined[rows] = refine_with_long_pairs(steps[rows], long_T[rows_long], long_stride)
        content.update(T_prev_cur=refined, T_prev_cur_direct=steps, long_stride=long_stride,
                       long_keys=[(names[si], i, j) for si, i, j in long_ds.pairs], T_long=long_T,
                       depth_cell=depth_cell, long_iters=long_iters, long_depth_from_model=depth_model is not None)
    return content


def ground_truth_prior(sequences, depth: float = 3.0) -> Dict[str, Any]:
    """A diagnostic, never a recipe: a prior file whose consecutive poses are the sequences'
    ground truth (T_prev_cur = T_world_prev^-1 T_world_cur), in the layout align_sequences
    writes. Training on it measures the ceiling a perfect pose sets for the depth
    (docs/TRAINING.md). Refused for a sequence without poses or with a missing one; `depth` is
    only recorded (the trainer's depth_init is what matters: the true translations are metric).
    The file says what it is: "ground_truth": True, and no alignment size or iterations (so it
    cannot be taken as an alignment's steps_from)."""
    from .data.common import relative_pose
    keys, steps = [], []
    for seq in sequences:
        if seq.poses is None:
            raise ValueError(f"{seq.name}: no ground-truth poses (groundtruth.txt)")
        finite = np.isfinite(seq.poses).all(axis=(1, 2))
        for i in range(len(seq) - 1):
            if not (finite[i] and finite[i + 1]):
                raise ValueError(f"{seq.name}: no ground-truth pose for frame {i if not finite[i] else i + 1}")
            keys.append((seq.name, i, i + 1))
            steps.append(torch.from_numpy(relative_pose(seq.poses[i], seq.poses[i + 1])).float())
    T = torch.stack(steps) if steps else torch.zeros(0, 4, 4)
    return {"format": PRIOR_FORMAT, "depth": float(depth), "size": [0, 0], "iters": 0,
            "keys": keys, "T_prev_cur": T, "ground_truth": True}


def merge_priors(contents: Sequence[Dict]) -> Dict:
    """One prior from several of disjoint sequences (rooms added to a training set later keep
    the poses their own alignment gave them). Only the consecutive poses are kept, in the given
    order: they are all PosePrior reads; the long pairs have already been folded into them.
    The priors must share the constant depth, which sets their translation scale."""
    if not contents:
        raise ValueError("merge_priors needs at least one prior")
    first = contents[0]
    seen: Dict[str, int] = {}
    for k, c in enumerate(contents):
        PosePrior(c)  # validates each
        if float(c["depth"]) != float(first["depth"]):
            raise ValueError(f"prior {k} has depth {c['depth']} (prior 0: {first['depth']}): "
                             "their translations have different scales")
        for name in sorted({str(key[0]) for key in c["keys"]}):
            if name in seen:
                raise ValueError(f"sequence {name} is in priors {seen[name]} and {k}")
            seen[name] = k
    dtype = first["T_prev_cur"].dtype
    return {"format": PRIOR_FORMAT, "depth": first["depth"], "size": first["size"], "iters": first["iters"],
            "keys": [key for c in contents for key in c["keys"]],
            "T_prev_cur": torch.cat([c["T_prev_cur"].to(dtype) for c in contents])}


def forward_camera_prior(content: Dict) -> Dict:
    """The prior with each sequence's mean sideways translation direction removed.

    Monocular alignment cannot tell a horizontal slope of the scene's inverse depth from a yaw
    error traded for a sideways translation (the bas-relief ambiguity: to first order the flows
    are the same). A depth that misses the slope, a constant's or a network's that learnt from
    such poses, so gives every step of a room one sideways angle beta (0.7-17 deg, 9 on
    average, on the 36 generated training rooms; its sign the turn's; docs/TRAINING.md). For a
    camera that on average looks where it goes (a robot's or a walker's forward camera; not a
    sideways sweep such as TUM fr1/xyz) the true mean is zero, so per sequence: beta = the mean
    of atan2(t_x, t_z) over its steps; each translation is turned by -beta about the camera's y
    axis, and its yaw moved by beta * t_z / depth, the rotation that sideways error was traded
    for at the prior's depth (to first order; tests/python/test_align.py). Only the consecutive
    poses are kept (what the trainer reads)."""
    PosePrior(content)  # validates
    T = content["T_prev_cur"].double()
    depth = float(content["depth"])
    names = [str(key[0]) for key in content["keys"]]
    out = T.clone()
    for name in sorted(set(names)):
        rows = [k for k, n in enumerate(names) if n == name]
        six = matrix_to_pose6(T[rows])
        t = six[:, 3:]
        beta = float(torch.atan2(t[:, 0], t[:, 2]).mean())
        c, s = math.cos(-beta), math.sin(-beta)
        turn = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)
        fixed = six.clone()
        fixed[:, 3:] = t @ turn.T
        fixed[:, 1] += beta * t[:, 2] / depth
        out[rows] = pose6_to_matrix(fixed)
    return {"format": PRIOR_FORMAT, "depth": content["depth"], "size": content["size"], "iters": content["iters"],
            "keys": list(content["keys"]), "T_prev_cur": out.to(content["T_prev_cur"].dtype)}


def load_prior(path) -> Dict:
    """A pose prior file's content (what align_pairs / merge_priors wrote), read through
    crocodvo.safe_load: UnsafeCheckpointError for a file that names anything but tensors,
    containers, numbers and strings. Not validated (PosePrior(content) does that)."""
    return load_checkpoint(path, kind="pose prior")


class PosePrior:
    """Consecutive-frame poses; `lookup` composes them for any stride."""

    def __init__(self, content: Dict):
        if content.get("format") != PRIOR_FORMAT:
            raise ValueError(f"not a pose prior (format {content.get('format')!r}, expected {PRIOR_FORMAT!r})")
        T = content["T_prev_cur"].double()
        self.depth = float(content["depth"])
        self.steps: Dict[Tuple[str, int], torch.Tensor] = {}
        for (name, i, j), Tij in zip(content["keys"], T):
            if j != i + 1:
                raise ValueError(f"pose prior entry {name} {i}->{j} is not between consecutive frames")
            self.steps[(str(name), int(i))] = Tij
        six = matrix_to_pose6(T) if len(T) else torch.ones(1, 6, dtype=torch.float64)
        # Typical magnitudes, to weigh rotation and translation errors alike in pose_prior_loss.
        self.rot_scale = float(six[:, :3].abs().mean().clamp_min(1e-6))
        self.trans_scale = float(six[:, 3:].abs().mean().clamp_min(1e-6))

    @staticmethod
    def load(path: str) -> "PosePrior":
        """Read through crocodvo.safe_load: UnsafeCheckpointError for a file that names anything
        but tensors, containers, numbers and strings."""
        return PosePrior(load_prior(path))

    def lookup(self, name: str, i: int, j: int) -> torch.Tensor:
        """T_prev_cur [4, 4] of frames i (prev) and j > i (cur)."""
        T = torch.eye(4, dtype=torch.float64)
        for k in range(i, j):
            step = self.steps.get((name, k))
            if step is None:
                raise KeyError(f"pose prior has no pose for {name} frames {k}->{k + 1}")
            T = T @ step
        return T.float()

    def lookup_batch(self, names: Sequence[str], index: torch.Tensor) -> torch.Tensor:
        """[B, 4, 4] for a batch's 'index' rows (sequence, prev, cur)."""
        return torch.stack([self.lookup(names[int(s)], int(i), int(j)) for s, i, j in index.tolist()])


def prior_errors(prior: "PosePrior", sequences, strides: Sequence[int] = (1, 4, 8)) -> Dict[str, float]:
    """A diagnostic against ground truth (which building the prior never reads): over the
    sequences that have poses (pairs with a NaN pose skipped), the mean rotation error of
    consecutive pairs and the mean and median translation direction error for each stride, in
    degrees. Empty without poses."""
    from .data.common import relative_pose

    rot: List[float] = []
    dirs: Dict[int, List[float]] = {int(s): [] for s in strides}
    for seq in sequences:
        if seq.poses is None:
            continue
        for s in dirs:
            for i in range(len(seq) - s):
                if not (np.isfinite(seq.poses[i]).all() and np.isfinite(seq.poses[i + s]).all()):
                    continue
                P = prior.lookup(seq.name, i, i + s).double()
                G = torch.from_numpy(relative_pose(seq.poses[i], seq.poses[i + s])).double()
                a, b = P[:3, 3], G[:3, 3]
                # atan2 of (sin, cos), as for the rotation: acos loses small angles to rounding.
                dirs[s].append(math.degrees(math.atan2(float(torch.linalg.cross(a, b).norm()), float(a @ b))))
                if s == 1:
                    err = matrix_to_axis_angle((P[:3, :3].T @ G[:3, :3])[None])[0]
                    rot.append(math.degrees(float(err.norm())))
    if not rot:
        return {}
    out = {"rotation_err_deg": float(np.mean(rot))}
    for s, v in dirs.items():
        if v:
            out[f"translation_dir_err_deg_s{s}"] = float(np.mean(v))
            out[f"translation_dir_err_deg_s{s}_median"] = float(np.median(v))
    return out


def pose_prior_loss(pose6_cur: torch.Tensor, pose6_prev: torch.Tensor, prior_T_prev_cur: torch.Tensor,
                    prior: PosePrior) -> torch.Tensor:
    """Mean L1 distance of the network's poses for (cur, prev) and (prev, cur) to the prior's
    T_prev_cur and its inverse, rotation and translation each divided by the prior's typical
    magnitude (so 1 means errors as large as the motion itself)."""
    target_cur = matrix_to_pose6(prior_T_prev_cur)
    target_prev = matrix_to_pose6(torch.linalg.inv(prior_T_prev_cur))

    def dist(p, t):
        return ((p[:, :3] - t[:, :3]).abs().mean() / prior.rot_scale
                + (p[:, 3:] - t[:, 3:]).abs().mean() / prior.trans_scale)

    return 0.25 * (dist(pose6_cur, target_cur) + dist(pose6_prev, target_prev))

