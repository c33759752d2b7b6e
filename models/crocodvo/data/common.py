"""Frame sequences, image I/O, resizing with matching intrinsics, and pairs of frames.

Every loader in this package (tum.py, kitti.py, nyu.py, folder.py) turns a dataset into a
list of `FrameSequence`s; `PairDataset` turns sequences into training pairs (prev = frame i,
cur = frame i + stride) at the configured resolution.

Pixel convention (as everywhere in crocodvo): pixel (u, v) is the centre of column u, row v.
Resizing W x H -> W' x H' with bilinear `align_corners=False` (the runtime's preprocessing)
maps u to (u + 0.5) W'/W - 0.5, so the intrinsics become
    fx' = fx sx,  fy' = fy sy,  cx' = (cx + 0.5) sx - 0.5,  cy' = (cy + 0.5) sy - 0.5
with sx = W'/W, sy = H'/H.

Frame sizes: `sequence_geometry` opens every frame's header. A sequence whose frames differ in
size is refused unless resize_frames (`--resize-frames`) is set; then each frame keeps its own
size, `FrameSequence.frame_intrinsics(i)` scales the intrinsics (given at width x height) to
it, and `PairDataset` resizes each frame to the training resolution with its own intrinsics.
Images: crocodvo.images (PNG, JPEG, PPM/PGM, BMP, TIFF through Pillow; errors name the file).
Intrinsics files: data/intrinsics.py (the form, the plausibility checks).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import InputError, IntrinsicsError
from ..images import IMAGE_EXTENSIONS, image_size, read_image, read_rgb, write_pnm  # noqa: F401 (re-exported)
from .intrinsics import (INTRINSICS_FORM, Intrinsics, check_intrinsics, load_intrinsics_file,  # noqa: F401
                         read_intrinsics_file, same_aspect)


# ---- resizing ---------------------------------------------------------------------------------
def scale_intrinsics(intr: Intrinsics, src_wh: Tuple[int, int], dst_wh: Tuple[int, int]) -> Intrinsics:
    """Intrinsics after resizing an image from src (W, H) to dst (W', H') (module docstring)."""
    fx, fy, cx, cy = intr
    sx, sy = dst_wh[0] / src_wh[0], dst_wh[1] / src_wh[1]
    return fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5


def intrinsics_matrix(intr: Intrinsics) -> torch.Tensor:
    fx, fy, cx, cy = intr
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float32)


def sequence_geometry(name: str, paths: Sequence[str], intrinsics: Sequence[float],
                      intrinsics_wh: Optional[Tuple[int, int]] = None, where: str = "intrinsics",
                      check: bool = True, resize_frames: bool = False,
                      mixed_wh: Optional[Tuple[int, int]] = None
                      ) -> Tuple[Intrinsics, int, int, Optional[List[Tuple[int, int]]]]:
    """(intrinsics, width, height, frame_sizes) of a sequence's frames `paths`.

    Every frame's header is read (a missing, empty, garbage or unsupported file raises
    ImageError naming it). intrinsics_wh: the resolution the intrinsics are given at (None: at
    the frames' own). Frames of one size: the intrinsics scaled to it (same aspect ratio
    only), width x height = that size, frame_sizes None. Frames of several sizes: InputError
    unless resize_frames; then the intrinsics stay at intrinsics_wh (which must be known),
    width x height = intrinsics_wh and frame_sizes lists each frame's size. mixed_wh: the
    resolution of intrinsics_wh-less intrinsics, for frames of several sizes only (a published
    calibration's). check: refuse implausible values (check_intrinsics; `where` names their
    source in the message)."""
    if not paths:
        raise InputError(f"{name}: no frames")
    sizes = [image_size(p) for p in paths]
    first = sizes[0]
    other = next((k for k, s in enumerate(sizes) if s != first), None)
    if other is not None:
        n_sizes = len(set(sizes))
        if not resize_frames:
            raise InputError(
                f"{name}: frames of different sizes: {paths[0]} is {first[0]}x{first[1]}, {paths[other]} is "
                f"{sizes[other][0]}x{sizes[other][1]} ({n_sizes} sizes among {len(paths)} frames); resize them "
                "to one size, or pass --resize-frames (resize_frames=True) to resize each frame to the training "
                "resolution with the intrinsics scaled for its own size")
        if intrinsics_wh is None:
            intrinsics_wh = mixed_wh
        if intrinsics_wh is None:
            raise IntrinsicsError(
                f"{where}: the frames of {name} have {n_sizes} sizes, so the intrinsics need the resolution "
                "they are given at: write them as 'fx fy cx cy width height' (intrinsics.txt)")
        intr = check_intrinsics(intrinsics, *intrinsics_wh, where) if check else tuple(float(x) for x in intrinsics)
        return intr, int(intrinsics_wh[0]), int(intrinsics_wh[1]), sizes
    w, h = first
    if intrinsics_wh is not None and tuple(intrinsics_wh) != (w, h):
        iw, ih = intrinsics_wh
        intr = check_intrinsics(intrinsics, iw, ih, where) if check else tuple(intrinsics)
        if not same_aspect((iw, ih), (w, h)):
            raise IntrinsicsError(
                f"{where}: the intrinsics are for {iw}x{ih} but the frames of {name} are {w}x{h}, another aspect "
                f"ratio (cropped frames?), so they cannot be scaled: give them at {w}x{h}")
        return tuple(float(x) for x in scale_intrinsics(intr, (iw, ih), (w, h))), w, h, None
    intr = check_intrinsics(intrinsics, w, h, where) if check else tuple(float(x) for x in intrinsics)
    return intr, w, h, None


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
    frame_sizes: Optional[List[Tuple[int, int]]] = None  # per frame (W, H) when they differ (resize_frames);
                                                        # intrinsics are then at (width, height)

    def __len__(self) -> int:
        return len(self.rgb_files)

    def frame_size(self, i: int) -> Tuple[int, int]:
        return (self.width, self.height) if self.frame_sizes is None else tuple(self.frame_sizes[i])

    def frame_intrinsics(self, i: int) -> Intrinsics:
        """Frame i's intrinsics at its own size (the sequence's when all frames share one)."""
        if self.frame_sizes is None or tuple(self.frame_sizes[i]) == (self.width, self.height):
            return self.intrinsics
        return scale_intrinsics(self.intrinsics, (self.width, self.height), tuple(self.frame_sizes[i]))

    def read_depth(self, i: int) -> Optional[np.ndarray]:
        """Metres, float32 [H, W], 0 = invalid; None if the frame has no depth file."""
        if self.depth_files is None or self.depth_files[i] is None:
            return None
        path = self.depth_files[i]
        raw = read_image(path)
        if raw.ndim == 3:
            if raw.shape[2] != 2:
                from ..errors import ImageError
                raise ImageError(f"{path}: a depth map with {raw.shape[2]} colour channels; depth must be a "
                                 "single-channel (grey) 8- or 16-bit image", path)
            raw = raw[:, :, 0]  # grey + alpha
        if self.depth_decoder is not None:
            return np.asarray(self.depth_decoder(raw), dtype=np.float32)
        return raw.astype(np.float32) / float(self.depth_scale)

    def has_poses(self) -> bool:
        return self.poses is not None and bool(np.isfinite(self.poses).all())


def relative_pose(T_world_prev: np.ndarray, T_world_cur: np.ndarray) -> np.ndarray:
    """T_prev_cur = T_world_prev^-1 T_world_cur (X_prev = R X_cur + t)."""
    return np.linalg.inv(T_world_prev) @ T_world_cur


class PairDataset(torch.utils.data.Dataset):
    """Pairs (prev = frame i, cur = frame i + s) for every stride s, resized to width x height.

    Items: 'cur', 'prev' float32 [3, H, W] in [0, 1]; 'K' [3, 3] at this resolution (the cur
    frame's, scaled from its own size);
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
        # Sequences of several frame sizes (resize_frames): each frame's own intrinsics, scaled
        # from its size to the training resolution, per distinct size.
        self._K_size: Dict[Tuple[int, Tuple[int, int]], torch.Tensor] = {}
        for si, seq in enumerate(self.sequences):
            for i, wh in enumerate(seq.frame_sizes or ()):
                key = (si, tuple(wh))
                if key not in self._K_size:
                    self._K_size[key] = intrinsics_matrix(scale_intrinsics(
                        seq.frame_intrinsics(i), tuple(wh), (self.width, self.height)))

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
        K = self._K[si] if seq.frame_sizes is None else self._K_size[(si, seq.frame_size(j))]
        item = {"cur": self.frame(si, j), "prev": self.frame(si, i), "K": K.clone(),
                "index": torch.tensor([si, i, j])}
        if self.with_depth:
            d = seq.read_depth(j)
            item["depth_cur"] = (resize_depth(d, self.width, self.height) if d is not None
                                 else torch.zeros(1, self.height, self.width))
        if seq.poses is not None:
            item["pose_prev_cur"] = torch.from_numpy(relative_pose(seq.poses[i], seq.poses[j])).float()
        return item
