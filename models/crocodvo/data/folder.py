"""A generic stream: a folder of frames plus intrinsics.

    <dir>/*.png | *.ppm     frames, in name order (zero-padded numbers sort correctly)
    <dir>/intrinsics.txt    'fx fy cx cy [width height]'  (or SC-Depth's cam.txt: a 3x3 K)

`intrinsics` given explicitly wins over the files. Sub-folders are not searched; use
`load_folder_root` for a folder of such folders (one sequence each).
"""
from __future__ import annotations

import os
from typing import List, Optional

from .common import IMAGE_EXTENSIONS, FrameSequence, Intrinsics, image_size, read_intrinsics_file


def load_image_folder(folder: str, intrinsics: Optional[Intrinsics] = None) -> FrameSequence:
    files = sorted(f for f in os.listdir(folder) if f.lower().endswith(IMAGE_EXTENSIONS))
    if not files:
        raise ValueError(f"{folder}: no PNG/PPM frames")
    paths = [os.path.join(folder, f) for f in files]
    w, h = image_size(paths[0])
    if intrinsics is None:
        for name in ("intrinsics.txt", "cam.txt"):
            p = os.path.join(folder, name)
            if os.path.isfile(p):
                intrinsics, wh = read_intrinsics_file(p)
                if wh is not None and wh != (w, h):
                    raise ValueError(f"{p}: intrinsics are for {wh[0]}x{wh[1]}, images are {w}x{h}")
                break
    if intrinsics is None:
        raise ValueError(f"{folder}: no intrinsics (intrinsics.txt or cam.txt) and none given")
    return FrameSequence(name=os.path.basename(os.path.normpath(folder)), rgb_files=paths,
                         intrinsics=tuple(float(x) for x in intrinsics), width=w, height=h)


def load_folder_root(root: str, intrinsics: Optional[Intrinsics] = None) -> List[FrameSequence]:
    """root itself if it holds frames, else each sub-folder that does."""
    if any(f.lower().endswith(IMAGE_EXTENSIONS) for f in os.listdir(root)):
        return [load_image_folder(root, intrinsics)]
    out = [load_image_folder(os.path.join(root, d), intrinsics) for d in sorted(os.listdir(root))
           if os.path.isdir(os.path.join(root, d))
           and any(f.lower().endswith(IMAGE_EXTENSIONS) for f in os.listdir(os.path.join(root, d)))]
    if not out:
        raise ValueError(f"{root}: no frame folders found")
    return out
