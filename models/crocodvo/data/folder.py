"""A generic stream: a folder of frames plus intrinsics.

    <dir>/*.png|jpg|jpeg|ppm|pgm|pnm|bmp|tif|tiff   frames, in name order (zero-padded numbers
                                                   sort correctly); crocodvo.images reads them
    <dir>/intrinsics.txt    'fx fy cx cy width height' (width x height: the resolution they are
                            given at; scaled to the frames' size), or 'fx fy cx cy' at the
                            frames' resolution, or a 3x3 matrix (data/intrinsics.py has the form)
    <dir>/cam.txt           SC-Depth's: a 3x3 matrix, read when there is no intrinsics.txt

`intrinsics` given explicitly (--intrinsics FX FY CX CY, at the frames' resolution) wins over
the files. Sub-folders are not searched; `load_folder_root` takes a folder of such folders
(one sequence each) or one such folder. Every frame's header is read: a bad file is named, and
frames of several sizes are refused unless resize_frames (common.sequence_geometry).
"""
from __future__ import annotations

import os
from typing import List, Optional, Sequence

from ..errors import InputError, IntrinsicsError
from ..images import FORMATS_TEXT, is_image_name
from .common import FrameSequence, Intrinsics, load_intrinsics_file, sequence_geometry
from .intrinsics import INTRINSICS_FORM


def _frames(folder: str) -> List[str]:
    return sorted(f for f in os.listdir(folder) if is_image_name(f) and os.path.isfile(os.path.join(folder, f)))


def load_image_folder(folder: str, intrinsics: Optional[Intrinsics] = None,
                      resize_frames: bool = False) -> FrameSequence:
    if not os.path.isdir(folder):
        raise InputError(f"{folder}: not a folder" if os.path.exists(folder) else f"{folder}: no such folder")
    files = _frames(folder)
    if not files:
        raise InputError(f"{folder}: no frames ({FORMATS_TEXT} files: .png .jpg .ppm .pgm .bmp .tif)")
    paths = [os.path.join(folder, f) for f in files]
    name = os.path.basename(os.path.normpath(folder))
    wh, where = None, "--intrinsics"
    if intrinsics is None:
        for fname in ("intrinsics.txt", "cam.txt"):
            p = os.path.join(folder, fname)
            if os.path.isfile(p):
                intrinsics, wh, where = load_intrinsics_file(p)
                break
    if intrinsics is None:
        raise IntrinsicsError(f"{folder}: no intrinsics: write {os.path.join(folder, 'intrinsics.txt')} as "
                              f"{INTRINSICS_FORM}, or pass --intrinsics FX FY CX CY")
    intr, w, h, sizes = sequence_geometry(folder, paths, intrinsics, wh, where, check=True,
                                          resize_frames=resize_frames)
    return FrameSequence(name=name, rgb_files=paths, intrinsics=intr, width=w, height=h, frame_sizes=sizes)


def load_folder_root(root: str, intrinsics: Optional[Intrinsics] = None, resize_frames: bool = False,
                     names: Optional[Sequence[str]] = None) -> List[FrameSequence]:
    """root itself if it holds frames (one sequence), else each sub-folder that does (sorted);
    names: only the sequences (folder names) listed."""
    if not os.path.isdir(root):
        raise InputError(f"{root}: not a folder" if os.path.exists(root) else f"{root}: no such folder")
    if _frames(root):
        dirs = [root]
    else:
        dirs = [os.path.join(root, d) for d in sorted(os.listdir(root))
                if os.path.isdir(os.path.join(root, d)) and _frames(os.path.join(root, d))]
        if not dirs:
            raise InputError(f"{root}: no frames ({FORMATS_TEXT}) in it or in its sub-folders")
    if names is not None:
        keep = set(names)
        dirs = [d for d in dirs if os.path.basename(os.path.normpath(d)) in keep]
        if not dirs:
            raise InputError(f"{root}: none of the sequences {', '.join(names)} is there")
    return [load_image_folder(d, intrinsics, resize_frames) for d in dirs]
