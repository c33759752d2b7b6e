"""KITTI raw (the Eigen split) for self-supervised training.

Expected layout (the KITTI raw download, unzipped in place):

    <root>/2011_09_26/calib_cam_to_cam.txt
    <root>/2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000000.png   (left colour; .jpg too)
    <root>/2011_09_26/2011_09_26_drive_0001_sync/image_03/data/...              (right colour)

Intrinsics come from calib_cam_to_cam.txt: P_rect_02 (P_rect_03 for image_03), K = P[:3, :3]
(the rectified camera), at the size of the drive's first image (S_rect_02 when present).

Split files (one frame per line), in either of the two formats in common use:
    2011_09_26/2011_09_26_drive_0002_sync 0000000069 l      (folder, frame index, l|r)
    2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png
A split restricts which frames are the `cur` of a pair; the previous frame (index - stride)
comes from the same drive folder. Without a split every frame of every drive is used.
KITTI raw has no dense depth; ground-truth depth (projected velodyne) is not read here.
"""
from __future__ import annotations

import os
from collections import OrderedDict
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..errors import InputError
from ..images import is_image_name
from .common import FrameSequence, Intrinsics, sequence_geometry

CAMERAS = {"l": "image_02", "r": "image_03", "2": "image_02", "3": "image_03"}


def read_calib_cam_to_cam(path: str) -> Dict[str, np.ndarray]:
    """'KEY: v v v ...' lines -> arrays (the calib_time line and non-numeric values are skipped)."""
    out = {}
    with open(path) as f:
        for line in f:
            if ":" not in line:
                continue
            key, val = line.split(":", 1)
            try:
                out[key.strip()] = np.array([float(x) for x in val.split()])
            except ValueError:
                continue
    return out


def kitti_intrinsics(calib_path: str, camera: str = "image_02") -> Tuple[Intrinsics, Optional[Tuple[int, int]]]:
    """((fx, fy, cx, cy), (width, height) from S_rect or None) of a rectified camera."""
    cam = camera[-2:]
    calib = read_calib_cam_to_cam(calib_path)
    key = f"P_rect_{cam}"
    if key not in calib or calib[key].size != 12:
        raise ValueError(f"{calib_path}: no 3x4 {key}")
    P = calib[key].reshape(3, 4)
    size = calib.get(f"S_rect_{cam}")
    wh = (int(round(size[0])), int(round(size[1]))) if size is not None and size.size == 2 else None
    return (float(P[0, 0]), float(P[1, 1]), float(P[0, 2]), float(P[1, 2])), wh


def parse_split_line(line: str) -> Tuple[str, str, int]:
    """-> (drive folder relative to root, camera folder, frame index)."""
    parts = line.split()
    if len(parts) >= 2 and parts[1].lstrip("-").isdigit():
        side = parts[2] if len(parts) > 2 else "l"
        if side not in CAMERAS:
            raise ValueError(f"split line {line!r}: side must be l or r")
        return parts[0].strip("/"), CAMERAS[side], int(parts[1])
    p = parts[0].replace("\\", "/")
    bits = p.split("/")
    if len(bits) < 4 or bits[-2] != "data" or not bits[-3].startswith("image_"):
        raise ValueError(f"split line {line!r}: expected 'folder index side' or '.../image_0X/data/N.png'")
    return "/".join(bits[:-3]), bits[-3], int(os.path.splitext(bits[-1])[0])


def read_split(path: str) -> List[Tuple[str, str, int]]:
    with open(path) as f:
        return [parse_split_line(l) for l in f if l.strip() and not l.lstrip().startswith("#")]


def load_kitti_drive(root: str, drive: str, camera: str = "image_02",
                     targets: Optional[Sequence[int]] = None, resize_frames: bool = False) -> FrameSequence:
    """One drive folder ('2011_09_26/2011_09_26_drive_0001_sync') as a FrameSequence."""
    ddir = os.path.join(root, drive, camera, "data")
    if not os.path.isdir(ddir):
        raise InputError(f"{ddir}: no such KITTI image folder")
    files = sorted(f for f in os.listdir(ddir) if is_image_name(f))
    if not files:
        raise InputError(f"{ddir}: no frames (PNG or JPEG)")
    indices = [int(os.path.splitext(f)[0]) for f in files]
    rgb = [os.path.join(ddir, f) for f in files]
    date = drive.split("/")[0]
    calib = os.path.join(root, date, "calib_cam_to_cam.txt")
    if not os.path.isfile(calib):
        raise InputError(f"{calib}: missing (KITTI intrinsics come from the date folder's calibration)")
    intr, s_rect = kitti_intrinsics(calib, camera)
    # P_rect at the frames' size (S_rect: the reference for frames of several sizes, resize_frames)
    intr, w, h, sizes = sequence_geometry(ddir, rgb, intr, None, f"{calib}: P_rect_{camera[-2:]}", check=False,
                                          resize_frames=resize_frames, mixed_wh=s_rect)
    tgt = None
    if targets is not None:
        where = {k: n for n, k in enumerate(indices)}
        missing = [t for t in targets if t not in where]
        if missing:
            raise ValueError(f"{ddir}: split frames {missing[:5]} not found")
        tgt = sorted(where[t] for t in targets)
    return FrameSequence(name=f"{drive}/{camera}", rgb_files=rgb, intrinsics=intr, width=w, height=h,
                         timestamps=np.array(indices, dtype=np.float64) / 10.0, targets=tgt, frame_sizes=sizes)


def load_kitti(root: str, split_file: Optional[str] = None, camera: str = "image_02",
               resize_frames: bool = False) -> List[FrameSequence]:
    """Drives of a split (its frames as targets), or every drive under root (all frames)."""
    if split_file is not None:
        groups: "OrderedDict[Tuple[str, str], List[int]]" = OrderedDict()
        for drive, cam, idx in read_split(split_file):
            groups.setdefault((drive, cam), []).append(idx)
        return [load_kitti_drive(root, d, c, t, resize_frames) for (d, c), t in groups.items()]
    out = []
    for date in sorted(os.listdir(root)):
        ddir = os.path.join(root, date)
        if not os.path.isdir(ddir):
            continue
        for drive in sorted(os.listdir(ddir)):
            if os.path.isdir(os.path.join(ddir, drive, camera, "data")):
                out.append(load_kitti_drive(root, f"{date}/{drive}", camera, resize_frames=resize_frames))
    if not out:
        raise InputError(f"{root}: no KITTI drive folders (<date>/<drive>/{camera}/data) found")
    return out
