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
from typing import NamedTuple, Optional

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
BUILD = os.environ.get("DVO_BUILD_DIR", os.path.join(ROOT, "build"))
LIBRARY = os.path.join(BUILD, "runtime", "dist", "libdvo.so")

# dvo_kernels, by family name (docs/KERNELS.md); None = DVO_KERNELS_AUTO.
KERNELS = {None: 0, "reference": 1, "x86_avx2": 2, "x86_vnni": 3, "arm_neon": 4, "arm_dotprod": 5}


class ModelOptions(C.Structure):
    _fields_ = [("kernels", C.c_int)]


class ModelInfo(C.Structure):
    _fields_ = [
        ("format_version_major", C.c_int), ("format_version_minor", C.c_int),
        ("width", C.c_int), ("height", C.c_int), ("patch_size", C.c_int),
        ("enc_dim", C.c_int), ("enc_depth", C.c_int), ("enc_heads", C.c_int),
        ("dec_dim", C.c_int), ("dec_depth", C.c_int), ("dec_heads", C.c_int),
        ("rope", C.c_int), ("dpt", C.c_int), ("adapter_dim", C.c_int),
        ("min_depth", C.c_float), ("max_depth", C.c_float),
        ("weight_bytes", C.c_size_t), ("num_tensors", C.c_int),
        ("name", C.c_char * 64), ("variant", C.c_char * 32),
        ("enc_mlp_dim", C.c_int), ("dec_mlp_dim", C.c_int), ("pose_hidden_dim", C.c_int),
        ("dpt_hooks", C.c_int * 4), ("dpt_layer_dims", C.c_int * 4),
        ("dpt_feature_dim", C.c_int), ("dpt_last_dim", C.c_int),
        ("kernels", C.c_char * 16), ("layers_packed_at_load", C.c_int), ("packed_bytes", C.c_size_t),
        ("load_ms", C.c_double),
    ]


class SessionOptions(C.Structure):
    _fields_ = [
        ("num_threads", C.c_int), ("input_width", C.c_int), ("input_height", C.c_int),
        ("pixel_format", C.c_int), ("arena", C.c_void_p), ("arena_size", C.c_size_t),
        ("self_check", C.c_int), ("fx", C.c_float), ("fy", C.c_float), ("cx", C.c_float), ("cy", C.c_float),
        ("pose_refine", C.c_int), ("pose_symmetric", C.c_int),
    ]


class Image(C.Structure):
    _fields_ = [("data", C.POINTER(C.c_uint8)), ("width", C.c_int), ("height", C.c_int), ("stride_bytes", C.c_int)]


class FrameResultC(C.Structure):
    _fields_ = [
        ("depth", C.POINTER(C.c_float)), ("depth_width", C.c_int), ("depth_height", C.c_int),
        ("depth_stride", C.c_int), ("pose", C.c_float * 16), ("pose6", C.c_float * 6),
        ("is_first_frame", C.c_int), ("frame_index", C.c_uint64),
        ("quality", C.c_float), ("confidence", C.POINTER(C.c_float)), ("pose_confidence", C.c_float),
    ]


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
    """The shared runtime with the prototypes set (without them ctypes would pass struct pointers and
    returned structs wrongly)."""
    lib = C.CDLL(path)
    P = C.POINTER
    lib.dvo_last_error.restype = C.c_char_p
    lib.dvo_last_error.argtypes = []
    lib.dvo_model_default_options.restype = ModelOptions
    lib.dvo_model_open_file_ex.restype = C.c_int
    lib.dvo_model_open_file_ex.argtypes = [C.c_char_p, P(ModelOptions), P(C.c_void_p)]
    lib.dvo_model_close.restype = None
    lib.dvo_model_close.argtypes = [C.c_void_p]
    lib.dvo_model_get_info.restype = C.c_int
    lib.dvo_model_get_info.argtypes = [C.c_void_p, P(ModelInfo)]
    lib.dvo_session_default_options.restype = SessionOptions
    lib.dvo_session_default_options.argtypes = []
    lib.dvo_session_create.restype = C.c_int
    lib.dvo_session_create.argtypes = [C.c_void_p, P(SessionOptions), P(C.c_void_p)]
    lib.dvo_session_destroy.restype = None
    lib.dvo_session_destroy.argtypes = [C.c_void_p]
    lib.dvo_session_reset.restype = C.c_int
    lib.dvo_session_reset.argtypes = [C.c_void_p]
    lib.dvo_session_push_frame.restype = C.c_int
    lib.dvo_session_push_frame.argtypes = [C.c_void_p, P(Image), P(FrameResultC)]
    return lib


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
        im = Image(img.ctypes.data_as(C.POINTER(C.c_uint8)), w, h, 3 * w)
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
