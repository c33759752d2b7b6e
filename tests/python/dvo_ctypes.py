"""A small ctypes binding over the runtime's C API (runtime/include/dvo/dvo.h), for tests that must
run the real C++ runtime from Python (tests/python/test_quantize.py).

Only what the tests need: open a model (optionally pinning a kernel family), read its info, create
a session, push RGB frames, copy each result out. The structures mirror dvo.h field by field, in
the header's order (ctypes applies the platform's C alignment rules, as the compiler does); the
header appends new fields at the end of a struct, so appending here keeps old fields in place.

    lib = load()                               # build/runtime/dist/libdvo.so ($DVO_BUILD_DIR)
    with Model(lib, "m.dvo") as m, Session(m, num_threads=2) as s:
        r = s.push(rgb)                        # uint8 [H][W][3] -> FrameResult (numpy copies)
"""
from __future__ import annotations

import ctypes as C
import os
import sys
from typing import NamedTuple, Optional

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
BUILD = os.environ.get("DVO_BUILD_DIR", os.path.join(ROOT, "build"))
LIBRARY = os.path.join(BUILD, "runtime", "dist", "libdvo.so")

# The structures and prototypes are the dvo package's (python/dvo/_capi.py), so the tests and the
# package read the same mirror of dvo.h.
sys.path.insert(0, os.path.join(ROOT, "python"))
from dvo import _capi  # noqa: E402

KERNELS = _capi.KERNELS
ModelInfo, FrameResultC = _capi.ModelInfo, _capi.FrameResult


class FrameResult(NamedTuple):
    depth: np.ndarray     # float32 [H][W], a copy (the session's buffer is reused next frame)
    pose: np.ndarray      # float64 [4][4], T_prev_cur
    pose6: np.ndarray     # float64 [6]: rx ry rz (axis-angle, radians), tx ty tz
    is_first_frame: bool
    frame_index: int
    quality: float
    pose_confidence: float  # -1 without pose refinement


class DvoError(RuntimeError):
    def __init__(self, call: str, status: int, message: str):
        super().__init__(f"{call}: status {status}: {message}")
        self.status = status


def load(path: str = LIBRARY) -> C.CDLL:
    """The shared runtime at `path` with the prototypes set (_capi.load: the ABI version checked)."""
    return _capi.load(path)


def _check(lib, call: str, status: int) -> None:
    if status != 0:
        raise DvoError(call, status, lib.dvo_last_error().decode(errors="replace"))


class Model:
    def __init__(self, lib, path: str, kernels: Optional[str] = None):
        self.lib = lib
        self.handle = C.c_void_p()
        opt = lib.dvo_model_default_options()
        opt.kernels = KERNELS[kernels]
        _check(lib, f"dvo_model_open_file_ex({path})",
               lib.dvo_model_open_file_ex(os.fsencode(path), C.byref(opt), C.byref(self.handle)))
        self.info = ModelInfo()
        _check(lib, "dvo_model_get_info", lib.dvo_model_get_info(self.handle, C.byref(self.info)))

    def close(self) -> None:
        if self.handle:
            self.lib.dvo_model_close(self.handle)
            self.handle = C.c_void_p()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Session:
    def __init__(self, model: Model, num_threads: int = 2, pose_refine_intrinsics=None, pose_symmetric: bool = True):
        """pose_refine_intrinsics (fx, fy, cx, cy) at the model's resolution turns pose_refine on;
        pose_symmetric False runs the paper's head alone (what the PyTorch model computes)."""
        self.model = model
        self.lib = model.lib
        self.handle = C.c_void_p()
        opt = self.lib.dvo_session_default_options()
        opt.num_threads = num_threads
        opt.pose_symmetric = int(pose_symmetric)
        if pose_refine_intrinsics is not None:
            opt.pose_refine = 1
            opt.fx, opt.fy, opt.cx, opt.cy = (float(v) for v in pose_refine_intrinsics)
        _check(self.lib, "dvo_session_create",
               self.lib.dvo_session_create(model.handle, C.byref(opt), C.byref(self.handle)))

    def push(self, rgb: np.ndarray) -> FrameResult:
        img = np.ascontiguousarray(rgb, dtype=np.uint8)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"push: expected uint8 [H][W][3], got {img.shape}")
        h, w = img.shape[:2]
        im = _capi.Image(img.ctypes.data, w, h, 3 * w)
        r = FrameResultC()
        _check(self.lib, "dvo_session_push_frame", self.lib.dvo_session_push_frame(self.handle, C.byref(im), C.byref(r)))
        rows = np.ctypeslib.as_array(r.depth, shape=(r.depth_height, r.depth_stride))
        depth = np.array(rows[:, :r.depth_width], dtype=np.float32, copy=True)
        return FrameResult(depth, np.array(r.pose, dtype=np.float64).reshape(4, 4),
                           np.array(r.pose6, dtype=np.float64), bool(r.is_first_frame), int(r.frame_index),
                           float(r.quality), float(r.pose_confidence))

    def reset(self) -> None:
        """The next push starts a new stream."""
        _check(self.lib, "dvo_session_reset", self.lib.dvo_session_reset(self.handle))

    def close(self) -> None:
        if self.handle:
            self.lib.dvo_session_destroy(self.handle)
            self.handle = C.c_void_p()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
