"""NYU Depth v2 raw video folders.

Expected layout: one folder per scene recording, as the raw archives unpack (the scene's
frames directly inside it):

    <root>/<scene>_<n>/r-<timestamp>-<counter>.ppm   colour, 640x480 (8-bit binary PPM)
    <root>/<scene>_<n>/d-<timestamp>-<counter>.pgm   raw Kinect depth (16-bit big-endian PGM)
    <root>/<scene>_<n>/a-<timestamp>-<counter>.dump  accelerometer (ignored)

Frames are ordered by the timestamp in the file name; each colour frame takes the nearest depth
frame within 0.05 s. Colour frames exported to PNG with the same names (r-<ts>-<n>.png) work
too. The raw depth values are the sensor's, not metres: `depth_from_raw` applies the NYU
toolbox's conversion 351.3 / (1092.5 - raw), clipped to [0, 10] m (raw >= 1092.5 invalid).
That depth is unregistered to the colour camera, so it is only a rough check; the standard
NYUv2 depth evaluation uses the 654 labelled test images, which are not read here.
Intrinsics: the NYU toolbox's colour camera (fx, fy, cx, cy) = (518.858, 519.470, 325.582,
253.736) at 640x480, unless given.
"""
from __future__ import annotations

import os
import re
from typing import List, Optional, Sequence

import numpy as np

from ..errors import InputError
from .common import FrameSequence, Intrinsics, sequence_geometry
from .tum import associate

NYU_INTRINSICS = (518.857901, 519.469611, 325.582449, 253.736166)
_NAME = re.compile(r"^([rd])-(\d+(?:\.\d+)?)-(\d+)\.(ppm|pgm|png)$", re.IGNORECASE)


def depth_from_raw(raw: np.ndarray) -> np.ndarray:
    raw = raw.astype(np.float64)
    with np.errstate(divide="ignore"):
        d = 351.3 / (1092.5 - raw)
    d = np.where((raw < 1092.5) & (raw > 0), d, 0.0)
    return np.clip(d, 0.0, 10.0).astype(np.float32)


def load_nyu_scene(scene_dir: str, intrinsics: Optional[Intrinsics] = None,
                   resize_frames: bool = False) -> FrameSequence:
    rgb, depth = [], []
    for f in os.listdir(scene_dir):
        m = _NAME.match(f)
        if m:
            (rgb if m.group(1).lower() == "r" else depth).append((float(m.group(2)), os.path.join(scene_dir, f)))
    if not rgb:
        raise InputError(f"{scene_dir}: no r-<timestamp>-<n>.ppm frames")
    rgb.sort()
    depth.sort()
    ts = np.array([t for t, _ in rgb])
    dfiles = None
    if depth:
        match = associate(ts, np.array([t for t, _ in depth]), 0.05)
        dfiles = [depth[m][1] if m >= 0 else None for m in match]
    files = [p for _, p in rgb]
    given = intrinsics is not None
    intr, w, h, sizes = sequence_geometry(scene_dir, files, intrinsics if given else NYU_INTRINSICS, None,
                                          "--intrinsics" if given else f"{scene_dir}: NYUv2's published intrinsics",
                                          check=given, resize_frames=resize_frames,
                                          mixed_wh=None if given else (640, 480))
    return FrameSequence(name=os.path.basename(os.path.normpath(scene_dir)), rgb_files=files,
                         intrinsics=intr, width=w, height=h,
                         timestamps=ts, depth_files=dfiles, depth_decoder=depth_from_raw, frame_sizes=sizes)


def load_nyu_raw(root: str, scenes: Optional[Sequence[str]] = None,
                 intrinsics: Optional[Intrinsics] = None, resize_frames: bool = False) -> List[FrameSequence]:
    """Every scene folder under root (or only the named ones), sorted by name."""
    names = sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d)))
    if scenes is not None:
        names = [n for n in names if n in set(scenes)]
    out = []
    for n in names:
        d = os.path.join(root, n)
        if any(_NAME.match(f) and f.lower().startswith("r-") for f in os.listdir(d)):
            out.append(load_nyu_scene(d, intrinsics, resize_frames))
    if not out:
        raise InputError(f"{root}: no NYUv2 raw scene folders (with r-<timestamp>-<n>.ppm) found")
    return out
