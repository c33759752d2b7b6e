"""Frame sequences, image I/O, resizing with matching intrinsics, and pairs of frames.

Every loader in this package (tum.py, kitti.py, nyu.py, folder.py) turns a dataset into a
list of `FrameSequence`s; `PairDataset` turns sequences into training pairs (prev = frame i,
cur = frame i + stride) at the configured resolution.

Pixel convention (as everywhere in crocodvo): pixel (u, v) is the centre of column u, row v.
Resizing W x H -> W' x H' with bilinear `align_corners=False` (the runtime's preprocessing)
maps u to (u + 0.5) W'/W - 0.5, so the intrinsics become
    fx' = fx sx,  fy' = fy sy,  cx' = (cx + 0.5) sx - 0.5,  cy' = (cy + 0.5) sy - 0.5
with sx = W'/W, sy = H'/H.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from .. import pngio

Intrinsics = Tuple[float, float, float, float]  # fx, fy, cx, cy
IMAGE_EXTENSIONS = (".png", ".ppm", ".pgm", ".pnm")


# ---- images ---------------------------------------------------------------------------------
def _read_pnm(path: str) -> np.ndarray:
    """Binary PGM (P5) / PPM (P6), 8 or 16 bit (16-bit samples are big-endian)."""
    with open(path, "rb") as f:
        data = f.read()
    magic = data[:2]
    if magic not in (b"P5", b"P6"):
        raise ValueError(f"{path}: only binary PGM (P5) and PPM (P6) are supported")
    vals, pos = [], 2
    while len(vals) < 3:
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            while data[pos:pos + 1] not in (b"\n", b""):
                pos += 1
            continue
        start = pos
        while not data[pos:pos + 1].isspace():
            pos += 1
        vals.append(int(data[start:pos]))
    pos += 1  # the single whitespace after maxval
    w, h, maxval = vals
    c = 3 if magic == b"P6" else 1
    dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
    img = np.frombuffer(data, dtype=dtype, count=w * h * c, offset=pos).reshape(h, w, c)
    img = img.astype(np.uint16 if maxval > 255 else np.uint8)
    return img[:, :, 0] if c == 1 else img


def write_pnm(path: str, img: np.ndarray) -> None:
    """Binary PGM/PPM writer (for fixtures): uint8/uint16, [H, W] or [H, W, 3]."""
    img = np.asarray(img)
    c = 1 if img.ndim == 2 else img.shape[2]
    magic = b"P5" if c == 1 else b"P6"
    maxval = 65535 if img.dtype == np.uint16 else 255
    body = img.astype(">u2").tobytes() if maxval > 255 else img.astype(np.uint8).tobytes()
    with open(path, "wb") as f:
        f.write(magic + f"\n{img.shape[1]} {img.shape[0]}\n{maxval}\n".encode() + body)


def read_image(path: str) -> np.ndarray:
    """PNG or binary PPM/PGM -> the stored array (uint8/uint16, [H, W] or [H, W, C])."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".png":
        return pngio.read_png(path)
    if ext in (".ppm", ".pgm", ".pnm"):
        return _read_pnm(path)
    raise ValueError(f"{path}: unsupported image format {ext!r} (PNG, PPM, PGM only; no JPEG decoder "
                     "without extra packages: convert the frames to PNG)")


def read_rgb(path: str) -> np.ndarray:
    """Any supported image as uint8 RGB [H, W, 3] (grey is replicated, alpha dropped,
    16-bit scaled down)."""
    img = read_image(path)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 2:
        img = np.repeat(img[:, :, :1], 3, axis=2)
    elif img.shape[2] == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img)


def image_size(path: str) -> Tuple[int, int]:
    """(width, height) from the file header."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".png":
        with open(path, "rb") as f:
            head = f.read(24)
        if head[:8] != pngio.PNG_SIGNATURE or head[12:16] != b"IHDR":
            raise ValueError(f"{path}: not a PNG file")
        w, h = struct.unpack(">II", head[16:24])
        return int(w), int(h)
    img = read_image(path)
    return img.shape[1], img.shape[0]


# ---- resizing ---------------------------------------------------------------------------------
def scale_intrinsics(intr: Intrinsics, src_wh: Tuple[int, int], dst_wh: Tuple[int, int]) -> Intrinsics:
    """Intrinsics after resizing an image from src (W, H) to dst (W', H') (module docstring)."""
    fx, fy, cx, cy = intr
    sx, sy = dst_wh[0] / src_wh[0], dst_wh[1] / src_wh[1]
    return fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5


def intrinsics_matrix(intr: Intrinsics) -> torch.Tensor:
    fx, fy, cx, cy = intr
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float32)


def resize_rgb(img: np.ndarray, width: int, height: int) -> torch.Tensor:
    """uint8 [H, W, 3] -> float32 [3, height, width] in [0, 1]; bilinear, align_corners=False,
    no antialias (what preprocess.images_to_tensor and the runtime do)."""
    x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div_(255.0)
    if x.shape[1:] != (height, width):
        x = F.interpolate(x[None], size=(height, width), mode="bilinear", align_corners=False)[0]
    return x.contiguous()


def resize_depth(depth: np.ndarray, width: int, height: int) -> torch.Tensor:
    """float [H, W] metres -> [1, height, width] by nearest neighbour at the pixel centres
    (0 = invalid stays 0; no mixing across depth edges)."""
    d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))
    h0, w0 = d.shape
    if (h0, w0) == (height, width):
        return d[None].clone()
    def src(n_dst, n_src):  # nearest source centre, ties upwards
        x = (torch.arange(n_dst, dtype=torch.float64) + 0.5) * (n_src / n_dst) - 0.5
        return torch.floor(x + 0.5).clamp(0, n_src - 1).long()
    rows, cols = src(height, h0), src(width, w0)
    return d[rows][:, cols][None].contiguous()


# ---- sequences --------------------------------------------------------------------------------
@dataclass
class FrameSequence:
    """One video: frame files in time order, their native intrinsics and optional ground truth.

    depth_files entries may be None (no depth for that frame); poses are camera-to-world
    T_world_cam (X_world = R X_cam + t), NaN-filled where a frame has no ground truth.
    targets: frame indices allowed as `cur` of a pair (None = all), e.g. a split file's list.
    """
    name: str
    rgb_files: List[str]
    intrinsics: Intrinsics
    width: int
    height: int
    timestamps: Optional[np.ndarray] = None
    depth_files: Optional[List[Optional[str]]] = None
    depth_scale: float = 5000.0      # stored value per metre (16-bit PNG/PGM depth)
    poses: Optional[np.ndarray] = None
    targets: Optional[List[int]] = None
    depth_decoder: Optional[object] = None  # callable(raw array) -> metres, overrides depth_scale

    def __len__(self) -> int:
        return len(self.rgb_files)

    def read_depth(self, i: int) -> Optional[np.ndarray]:
        """Metres, float32 [H, W], 0 = invalid; None if the frame has no depth file."""
        if self.depth_files is None or self.depth_files[i] is None:
            return None
        raw = read_image(self.depth_files[i])
        if raw.ndim == 3:
            raw = raw[:, :, 0]
        if self.depth_decoder is not None:
            return np.asarray(self.depth_decoder(raw), dtype=np.float32)
        return raw.astype(np.float32) / float(self.depth_scale)

    def has_poses(self) -> bool:
        return self.poses is not None and bool(np.isfinite(self.poses).all())


def read_intrinsics_file(path: str) -> Tuple[Intrinsics, Optional[Tuple[int, int]]]:
    """'fx fy cx cy [width height]' on one line (synthetic.py writes this), or a 3x3 matrix
    on three lines (SC-Depth's cam.txt). Returns ((fx, fy, cx, cy), (width, height) or None)."""
    with open(path) as f:
        rows = [line.split() for line in f if line.strip() and not line.lstrip().startswith("#")]
    vals = [float(x) for r in rows for x in r]
    if len(rows) >= 3 and all(len(r) == 3 for r in rows[:3]):
        k = np.array(vals[:9]).reshape(3, 3)
        return (float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])), None
    if len(vals) >= 6:
        return (vals[0], vals[1], vals[2], vals[3]), (int(vals[4]), int(vals[5]))
    if len(vals) == 4:
        return (vals[0], vals[1], vals[2], vals[3]), None
    raise ValueError(f"{path}: expected 'fx fy cx cy [width height]' or a 3x3 matrix")


def relative_pose(T_world_prev: np.ndarray, T_world_cur: np.ndarray) -> np.ndarray:
    """T_prev_cur = T_world_prev^-1 T_world_cur (X_prev = R X_cur + t)."""
    return np.linalg.inv(T_world_prev) @ T_world_cur


class PairDataset(torch.utils.data.Dataset):
    """Pairs (prev = frame i, cur = frame i + s) for every stride s, resized to width x height.

    Items: 'cur', 'prev' float32 [3, H, W] in [0, 1]; 'K' [3, 3] at this resolution;
    'index' (sequence, prev frame, cur frame); with with_depth, 'depth_cur' [1, H, W]
    (metres, 0 = invalid; zeros when missing); with ground-truth poses, 'pose_prev_cur' [4, 4].
    cache=True keeps the resized frames in memory (uint8) after the first read.
    """

    def __init__(self, sequences: Sequence[FrameSequence], width: int, height: int,
                 strides: Sequence[int] = (1,), with_depth: bool = False, cache: bool = False):
        self.sequences = list(sequences)
        self.width, self.height = int(width), int(height)
        self.strides = tuple(int(s) for s in strides)
        if not self.strides or min(self.strides) < 1:
            raise ValueError(f"strides must be >= 1, got {strides}")
        self.with_depth = with_depth
        self.cache = cache
        self._cache: Dict[Tuple[int, int], torch.Tensor] = {}
        self.pairs: List[Tuple[int, int, int]] = []
        for si, seq in enumerate(self.sequences):
            targets = range(len(seq)) if seq.targets is None else seq.targets
            for j in targets:
                for s in self.strides:
                    if 0 <= j - s and j < len(seq):
                        self.pairs.append((si, j - s, j))
        self._K = [intrinsics_matrix(scale_intrinsics(seq.intrinsics, (seq.width, seq.height),
                                                       (self.width, self.height)))
                   for seq in self.sequences]

    def __len__(self) -> int:
        return len(self.pairs)

    def frame(self, si: int, i: int) -> torch.Tensor:
        key = (si, i)
        if key in self._cache:
            return self._cache[key].float().div_(255.0)
        img = resize_rgb(read_rgb(self.sequences[si].rgb_files[i]), self.width, self.height)
        if self.cache:
            self._cache[key] = (img * 255.0).round().to(torch.uint8)
            return self._cache[key].float().div_(255.0)
        return img

    def __getitem__(self, idx: int) -> Dict[str, torch.Tensor]:
        si, i, j = self.pairs[idx]
        seq = self.sequences[si]
        item = {"cur": self.frame(si, j), "prev": self.frame(si, i), "K": self._K[si].clone(),
                "index": torch.tensor([si, i, j])}
        if self.with_depth:
            d = seq.read_depth(j)
            item["depth_cur"] = (resize_depth(d, self.width, self.height) if d is not None
                                 else torch.zeros(1, self.height, self.width))
        if seq.poses is not None:
            item["pose_prev_cur"] = torch.from_numpy(relative_pose(seq.poses[i], seq.poses[j])).float()
        return item
