"""CroCo-DVO from Python: the runtime's C API (libdvo) through ctypes, frames and depth as numpy.

    import dvo
    with dvo.Model("models/zoo/crocodvo-small-trained.dvo") as model, \\
         dvo.Session(model, threads=2, intrinsics=(114.25, 114.25, 79.5, 63.5), pose_refine=True) as s:
        for rgb in frames:                      # uint8 [H][W][3], any row stride
            r = s.push(rgb)                     # r.depth (float32 [h][w], a copy), r.pose (4x4 T_prev_cur)

docs/API.md, "Python", says what each call does; the runtime's own rules (options refused naming the
field, frames of the session's size only) hold as in C. ctypes releases the GIL during every call
into the library, so other Python threads run while a frame is computed.
"""
from __future__ import annotations

import ctypes as C
import os
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from . import _capi
from ._capi import ABI_VERSION, KERNELS

__all__ = ["Model", "Session", "Frame", "ModelInfo", "DvoError", "version", "ABI_VERSION", "KERNELS"]


class DvoError(RuntimeError):
    """A call the runtime refused: `status` (the dvo_status value), `status_name` ("DVO_ERROR_..."),
    `message` (dvo_last_error's text)."""

    def __init__(self, call: str, status: int, message: str):
        self.call, self.status, self.message = call, status, message
        self.status_name = _capi.STATUS_NAMES.get(status, f"status {status}")
        super().__init__(f"{call}: {self.status_name}: {message}")


def _check(lib, call: str, status: int) -> None:
    if status != 0:
        raise DvoError(call, status, lib.dvo_last_error().decode(errors="replace"))


def version() -> str:
    """libdvo's version, e.g. "0.3.0"."""
    return _capi.load().dvo_version_string().decode()


@dataclass(frozen=True)
class ModelInfo:
    """dvo_model_info's fields a caller uses (the rest: Model.raw_info)."""
    name: str
    variant: str
    width: int        # the resolution the model runs at
    height: int
    min_depth: float
    max_depth: float
    kernels: str      # the kernel family that runs it
    weight_bytes: int
    format_version: Tuple[int, int]


@dataclass(frozen=True)
class Frame:
    """One push's results, copied out of the session."""
    depth: np.ndarray            # float32 [H][W] at the model's resolution (a copy)
    pose: np.ndarray             # float64 [4][4], T_prev_cur (identity on a stream's first frame)
    pose6: np.ndarray            # float64 [6]: rx ry rz (axis-angle, radians), tx ty tz
    is_first_frame: bool
    frame_index: int             # 0-based since creation or reset
    quality: float               # the self-check's score, -1 when not computed
    confidence: Optional[np.ndarray]  # float32 [H][W] with the self-check, else None (a copy)
    pose_confidence: float       # the refinement's inlier share, -1 when not computed


class _Handle:
    """An opaque C handle closed by `_destroy` (a dvo_* function name): `with`, close() and garbage
    collection all close it once; a closed one is refused by name."""
    _what = "handle"
    _destroy = ""

    def __init__(self):
        self._handle = C.c_void_p()

    @property
    def handle(self) -> C.c_void_p:
        if not self._handle:
            raise ValueError(f"the {self._what} is closed")
        return self._handle

    def close(self) -> None:
        if getattr(self, "_handle", None):
            getattr(self._lib, self._destroy)(self._handle)
            self._handle = C.c_void_p()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()


class Model(_Handle):
    """A .dvo model, opened from a path or from bytes (copied into 64-byte aligned memory the model
    keeps). kernels: None (the best family this CPU runs) or a family name (KERNELS). Close its
    sessions before it (as in C)."""
    _what, _destroy = "model", "dvo_model_close"

    def __init__(self, source: Union[str, os.PathLike, bytes, bytearray, memoryview], kernels: Optional[str] = None,
                 library: Optional[str] = None):
        super().__init__()
        self._lib = _capi.load(library)
        self._buffer = None
        if kernels not in KERNELS:
            raise ValueError(f"kernels must be one of {sorted(k for k in KERNELS if k)} or None, got {kernels!r}")
        opt = self._lib.dvo_model_default_options()
        opt.kernels = KERNELS[kernels]
        if isinstance(source, (bytes, bytearray, memoryview)):
            data = memoryview(source).cast("B")
            # The runtime reads the model in place: it must outlive the handle, 64-byte aligned.
            raw = np.empty(len(data) + 64, np.uint8)
            offset = (-raw.ctypes.data) % 64
            self._buffer = raw[offset:offset + len(data)]
            self._buffer[:] = np.frombuffer(data, np.uint8)
            status = self._lib.dvo_model_open_memory_ex(self._buffer.ctypes.data, len(data), C.byref(opt),
                                                        C.byref(self._handle))
            _check(self._lib, "dvo_model_open_memory", status)
        else:
            path = os.fspath(source)
            status = self._lib.dvo_model_open_file_ex(os.fsencode(path), C.byref(opt), C.byref(self._handle))
            _check(self._lib, f"dvo_model_open_file({path})", status)
        self.raw_info = _capi.ModelInfo()
        _check(self._lib, "dvo_model_get_info", self._lib.dvo_model_get_info(self._handle, C.byref(self.raw_info)))
        i = self.raw_info
        self.info = ModelInfo(i.name.decode(), i.variant.decode(), i.width, i.height, i.min_depth, i.max_depth,
                              i.kernels.decode(), int(i.weight_bytes), (i.format_version_major, i.format_version_minor))



def _scaled_intrinsics(k: Sequence[float], given_at: Tuple[int, int], model_wh: Tuple[int, int]) -> Tuple[float, ...]:
    """fx fy cx cy at given_at (w, h) to the model's resolution, pixel centres at integer
    coordinates (the runtime's resize convention, as the tools scale them)."""
    if len(k) != 4:
        raise ValueError(f"intrinsics must be (fx, fy, cx, cy), got {len(k)} values")
    sx, sy = model_wh[0] / given_at[0], model_wh[1] / given_at[1]
    fx, fy, cx, cy = (float(v) for v in k)
    return fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5


class Session(_Handle):
    """One video stream on a model (dvo_session): the arena is allocated once here; push() runs a
    frame. One thread at a time per session; sessions of one model run concurrently.

    input_size (w, h): the frames' size (None: the model's; others are resized). pixel_format:
    "rgb" or "bgr" (OpenCV's order). intrinsics (fx, fy, cx, cy) in pixels at `intrinsics_size`
    (default: the frames' size), needed by self_check and pose_refine. pose_symmetric False: the
    paper's pose head alone."""
    _what, _destroy = "session", "dvo_session_destroy"

    def __init__(self, model: Model, threads: int = 2, input_size: Optional[Tuple[int, int]] = None,
                 pixel_format: str = "rgb", intrinsics: Optional[Sequence[float]] = None,
                 intrinsics_size: Optional[Tuple[int, int]] = None, self_check: bool = False,
                 pose_refine: bool = False, pose_symmetric: bool = True):
        super().__init__()
        self.model = model
        self._lib = model._lib
        if pixel_format not in _capi.PIXEL_FORMATS:
            raise ValueError(f"pixel_format must be 'rgb' or 'bgr', got {pixel_format!r}")
        opt = self._lib.dvo_session_default_options()
        opt.num_threads = int(threads)
        if input_size is not None:
            opt.input_width, opt.input_height = (int(v) for v in input_size)
        opt.pixel_format = _capi.PIXEL_FORMATS[pixel_format]
        opt.self_check, opt.pose_refine, opt.pose_symmetric = int(self_check), int(pose_refine), int(pose_symmetric)
        model_wh = (model.info.width, model.info.height)
        if intrinsics is not None:
            frames_wh = tuple(input_size) if input_size is not None else model_wh
            opt.fx, opt.fy, opt.cx, opt.cy = _scaled_intrinsics(intrinsics, intrinsics_size or frames_wh, model_wh)
        self.arena = _capi.ArenaInfo()
        _check(self._lib, "dvo_session_arena_size",
               self._lib.dvo_session_arena_size(model.handle, C.byref(opt), C.byref(self.arena)))
        _check(self._lib, "dvo_session_create", self._lib.dvo_session_create(model.handle, C.byref(opt),
                                                                             C.byref(self._handle)))
        self.options = opt
        self.input_size = (opt.input_width or model_wh[0], opt.input_height or model_wh[1])
        # Made once: a push allocates nothing but the copies it returns.
        self._image = _capi.Image()
        self._result = _capi.FrameResult()

    def _frame_view(self, frame: np.ndarray) -> np.ndarray:
        """frame itself when the runtime can read it in place (uint8, [H][W][3] with 3-byte pixels
        and contiguous channels, any positive row stride), else a contiguous copy."""
        a = np.asarray(frame)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"push: expected a uint8 [H][W][3] array, got {a.dtype} {list(a.shape)}")
        w, h = self.input_size
        if (a.shape[1], a.shape[0]) != (w, h):
            raise ValueError(f"push: the frame is {a.shape[1]}x{a.shape[0]}, the session takes {w}x{h} "
                             "(input_size)")
        if a.strides[2] != 1 or a.strides[1] != 3 or a.strides[0] < 3 * w:
            a = np.ascontiguousarray(a)
        return a

    def push(self, frame: np.ndarray) -> Frame:
        """Runs one frame: uint8 [H][W][3] of the session's input size, in its pixel format."""
        a = self._frame_view(frame)
        im, r = self._image, self._result
        im.data, im.width, im.height, im.stride_bytes = a.ctypes.data, a.shape[1], a.shape[0], a.strides[0]
        _check(self._lib, "dvo_session_push_frame",
               self._lib.dvo_session_push_frame(self.handle, C.byref(im), C.byref(r)))
        h, w, stride = r.depth_height, r.depth_width, r.depth_stride

        def copy_map(p):
            return np.array(np.ctypeslib.as_array(p, shape=(h, stride))[:, :w], dtype=np.float32, copy=True)

        return Frame(copy_map(r.depth), np.array(r.pose, dtype=np.float64).reshape(4, 4),
                     np.array(r.pose6, dtype=np.float64), bool(r.is_first_frame), int(r.frame_index),
                     float(r.quality), copy_map(r.confidence) if r.confidence else None, float(r.pose_confidence))

    def reset(self) -> None:
        """The next push starts a new stream (its pose is the identity)."""
        _check(self._lib, "dvo_session_reset", self._lib.dvo_session_reset(self.handle))

    @property
    def stats(self) -> dict:
        """dvo_session_get_stats: frames, encoder runs, arena bytes, the last frame's stage times (ms)."""
        s = _capi.SessionStats()
        _check(self._lib, "dvo_session_get_stats", self._lib.dvo_session_get_stats(self.handle, C.byref(s)))
        return {name: getattr(s, name) for name, _ in _capi.SessionStats._fields_}
