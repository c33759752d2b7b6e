"""TUM RGB-D and Bonn RGB-D Dynamic sequences (and synthetic.py's output, the same layout).

Expected layout of one sequence folder (as the datasets ship):

    <seq>/rgb.txt          '# ...' lines, then 'timestamp rgb/<timestamp>.png'
    <seq>/depth.txt        same, for 'depth/<timestamp>.png' (16-bit, metres * 5000)
    <seq>/groundtruth.txt  'timestamp tx ty tz qx qy qz qw' (camera-to-world)
    <seq>/intrinsics.txt   optional, 'fx fy cx cy [width height]' (synthetic.py writes it; the
                           forms and checks: data/intrinsics.py)

Association (as TUM's associate.py, max difference 0.02 s, no offset): every rgb frame takes
the nearest depth frame and the nearest ground-truth pose; a frame whose nearest partner is
further than max_dt apart gets no depth (None) / no pose (NaN). The rgb list is the sequence.

Intrinsics, in order of precedence: the `intrinsics` argument, <seq>/intrinsics.txt, the
published calibration picked by the folder name (freiburg1/2/3 for TUM, "bonn" for Bonn), the
TUM ROS default (525, 525, 319.5, 239.5). The datasets' images are 640x480; TUM fr1/fr2 images
are not undistorted (the usual practice for self-supervised depth on TUM is to ignore that).
Intrinsics a user gives (the file, the argument) are checked (data/intrinsics.py); the published
ones are used as they are. Every frame listed in rgb.txt must exist and be readable (its header
is read here) and all must share one size unless resize_frames (data/common.py).
"""
from __future__ import annotations

import os
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..errors import InputError
from .common import FrameSequence, Intrinsics, load_intrinsics_file, sequence_geometry

# Published pinhole calibrations (fx, fy, cx, cy) at 640x480.
TUM_INTRINSICS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}
TUM_DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)
BONN_INTRINSICS = (542.822841, 542.576870, 315.593520, 237.756098)
DEPTH_SCALE = 5000.0
MAX_DT = 0.02


def read_list(path: str, min_fields: int = 2) -> List[List[str]]:
    """Non-comment, non-empty lines of a TUM list file, split on whitespace (commas too); each
    starts with a timestamp and has at least min_fields fields (InputError with the line)."""
    rows = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if line and not line.startswith("#"):
                row = line.replace(",", " ").split()
                try:
                    float(row[0])
                    ok = len(row) >= min_fields
                except ValueError:
                    ok = False
                if not ok:
                    raise InputError(f"{path}: line {n}: expected 'timestamp' and {min_fields - 1} more field(s) "
                                     f"(TUM format), got {line[:80]!r}")
                rows.append(row)
    return rows


def quat_to_rotmat(q: Sequence[float]) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_trajectory(path: str) -> Tuple[np.ndarray, np.ndarray]:
    """TUM trajectory file -> timestamps (N,), camera-to-world poses (N, 4, 4)."""
    rows = read_list(path, min_fields=8)
    ts = np.array([float(r[0]) for r in rows], dtype=np.float64)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    for k, r in enumerate(rows):
        try:
            v = [float(x) for x in r[1:8]]
        except ValueError:
            raise InputError(f"{path}: line '{' '.join(r)[:80]}': expected 'timestamp tx ty tz qx qy qz qw'") from None
        poses[k, :3, 3] = v[:3]
        poses[k, :3, :3] = quat_to_rotmat(v[3:7])
    return ts, poses


def associate(query: np.ndarray, ref: np.ndarray, max_dt: float = MAX_DT) -> np.ndarray:
    """For every query timestamp the index of the nearest ref timestamp, -1 if > max_dt away."""
    query = np.asarray(query, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if len(ref) == 0:
        return np.full(len(query), -1, dtype=np.int64)
    order = np.argsort(ref)
    rs = ref[order]
    pos = np.clip(np.searchsorted(rs, query), 1, max(len(rs) - 1, 1))
    left = np.clip(pos - 1, 0, len(rs) - 1)
    right = np.clip(pos, 0, len(rs) - 1)
    best = np.where(np.abs(rs[left] - query) <= np.abs(rs[right] - query), left, right)
    idx = order[best]
    return np.where(np.abs(ref[idx] - query) <= max_dt, idx, -1).astype(np.int64)


def default_intrinsics(seq_dir: str, kind: str = "tum") -> Intrinsics:
    name = os.path.basename(os.path.normpath(seq_dir)).lower()
    if kind == "bonn" or "bonn" in name:
        return BONN_INTRINSICS
    for key, intr in TUM_INTRINSICS.items():
        if key in name:
            return intr
    return TUM_DEFAULT_INTRINSICS


def load_tum_sequence(seq_dir: str, intrinsics: Optional[Intrinsics] = None, kind: str = "tum",
                      max_dt: float = MAX_DT, resize_frames: bool = False) -> FrameSequence:
    """One TUM / Bonn / synthetic sequence folder as a FrameSequence (module docstring)."""
    rgb_rows = read_list(os.path.join(seq_dir, "rgb.txt"))
    if not rgb_rows:
        raise InputError(f"{seq_dir}: rgb.txt lists no frames")
    ts = np.array([float(r[0]) for r in rgb_rows])
    rgb_files = [os.path.join(seq_dir, r[1]) for r in rgb_rows]

    depth_files = None
    depth_path = os.path.join(seq_dir, "depth.txt")
    if os.path.isfile(depth_path):
        drows = read_list(depth_path)
        dts = np.array([float(r[0]) for r in drows])
        match = associate(ts, dts, max_dt)
        depth_files = [os.path.join(seq_dir, drows[m][1]) if m >= 0 else None for m in match]

    poses = None
    gt_path = os.path.join(seq_dir, "groundtruth.txt")
    if os.path.isfile(gt_path):
        gts, gposes = read_trajectory(gt_path)
        match = associate(ts, gts, max_dt)
        poses = np.full((len(ts), 4, 4), np.nan)
        poses[match >= 0] = gposes[match[match >= 0]]

    intr_path = os.path.join(seq_dir, "intrinsics.txt")
    wh, where, check = None, "--intrinsics", True
    if intrinsics is None and os.path.isfile(intr_path):
        intrinsics, wh, where = load_intrinsics_file(intr_path)
    if intrinsics is None:
        # The published calibrations are at 640x480; used as they are (frames of one size), or
        # at 640x480 for frames of several sizes (resize_frames).
        intrinsics, wh, where, check = default_intrinsics(seq_dir, kind), None, f"{seq_dir}: published intrinsics", False
    intr, w, h, sizes = sequence_geometry(seq_dir, rgb_files, intrinsics, wh, where, check=check,
                                          resize_frames=resize_frames, mixed_wh=None if check else (640, 480))
    return FrameSequence(name=os.path.basename(os.path.normpath(seq_dir)), rgb_files=rgb_files,
                         intrinsics=intr, width=w, height=h,
                         timestamps=ts, depth_files=depth_files, depth_scale=DEPTH_SCALE,
                         poses=poses, frame_sizes=sizes)


def find_tum_sequences(root: str) -> List[str]:
    """Sequence folders under root (root itself if it has rgb.txt), sorted by name."""
    if os.path.isfile(os.path.join(root, "rgb.txt")):
        return [root]
    out = []
    for name in sorted(os.listdir(root)):
        d = os.path.join(root, name)
        if os.path.isfile(os.path.join(d, "rgb.txt")):
            out.append(d)
    if not out:
        raise InputError(f"{root}: no TUM-style sequence (a folder with rgb.txt) found")
    return out


def load_tum_root(root: str, intrinsics: Optional[Intrinsics] = None, kind: str = "tum",
                  names: Optional[Sequence[str]] = None, resize_frames: bool = False) -> List[FrameSequence]:
    """Every sequence under root (optionally only those whose folder name is in names)."""
    dirs = find_tum_sequences(root)
    if names is not None:
        keep = set(names)
        dirs = [d for d in dirs if os.path.basename(os.path.normpath(d)) in keep]
    if names is not None and not dirs:
        raise InputError(f"{root}: none of the sequences {', '.join(names)} (folders with rgb.txt) is there")
    return [load_tum_sequence(d, intrinsics, kind, resize_frames=resize_frames) for d in dirs]
