"""Dataset loaders for self-supervised CroCo-DVO training (see each module for its layout).

`load_sequences(kind, root, ...)` dispatches: 'tum', 'bonn', 'synthetic' (TUM layout),
'kitti' (raw + optional Eigen split), 'nyuv2' (raw video folders), 'folder' (frames +
intrinsics). `PairDataset` makes training pairs out of the sequences.
"""
from __future__ import annotations

import os
from typing import List, Optional

from ..errors import InputError
from .common import (FrameSequence, PairDataset, intrinsics_matrix, read_image, read_rgb,
                     relative_pose, resize_depth, resize_rgb, scale_intrinsics, write_pnm)
from .folder import load_folder_root, load_image_folder
from .kitti import load_kitti, load_kitti_drive
from .nyu import load_nyu_raw, load_nyu_scene
from .tum import associate, load_tum_root, load_tum_sequence

DATASET_KINDS = ("tum", "bonn", "synthetic", "kitti", "nyuv2", "folder")


def load_sequences(kind: str, root: str, split_file: Optional[str] = None, intrinsics=None,
                   names=None, resize_frames: bool = False) -> List[FrameSequence]:
    """The sequences of a dataset. Bad input raises InputError (a ValueError) naming the file:
    a frame that is missing, empty, garbage or of an unsupported format, an intrinsics file
    not in the documented form or with implausible values, frames of several sizes without
    resize_frames (data/common.py, data/intrinsics.py)."""
    if intrinsics is not None:
        intrinsics = tuple(float(x) for x in intrinsics)
    if not os.path.exists(root):
        raise InputError(f"{root}: no such folder (--data-root / --eval-root)")
    if kind in ("tum", "bonn", "synthetic"):
        return load_tum_root(root, intrinsics, kind="bonn" if kind == "bonn" else "tum", names=names,
                             resize_frames=resize_frames)
    if kind == "kitti":
        return load_kitti(root, split_file, resize_frames=resize_frames)
    if kind == "nyuv2":
        return load_nyu_raw(root, names, intrinsics, resize_frames)
    if kind == "folder":
        return load_folder_root(root, intrinsics, resize_frames, names)
    raise InputError(f"unknown dataset kind {kind!r}; known: {', '.join(DATASET_KINDS)}")


__all__ = ["DATASET_KINDS", "FrameSequence", "PairDataset", "load_sequences", "load_tum_sequence",
           "load_tum_root", "load_kitti", "load_kitti_drive", "load_nyu_raw", "load_nyu_scene",
           "load_image_folder", "load_folder_root", "associate", "intrinsics_matrix", "read_image",
           "read_rgb", "relative_pose", "resize_depth", "resize_rgb", "scale_intrinsics", "write_pnm"]
