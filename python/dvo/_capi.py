"""The C API's structures and prototypes (runtime/include/dvo/dvo.h), for ctypes.

The structures mirror dvo.h field by field, in the header's order (ctypes applies the platform's C
alignment rules, as the compiler does). The header appends new fields at the end of a struct, so
appending here keeps the old ones in place; ABI_VERSION is the header's major.minor these mirror,
and load() refuses a library of another one (0.x: every minor may change the ABI).
"""
from __future__ import annotations

import ctypes as C
import ctypes.util
import os
from typing import Optional

ABI_VERSION = (0, 3)

# dvo_kernels, by family name (docs/KERNELS.md); None = DVO_KERNELS_AUTO.
KERNELS = {None: 0, "reference": 1, "x86_avx2": 2, "x86_vnni": 3, "arm_neon": 4, "arm_dotprod": 5, "arm_i8mm": 6}
PIXEL_FORMATS = {"rgb": 0, "bgr": 1}
STATUS_NAMES = {0: "DVO_OK", 1: "DVO_ERROR_INVALID_ARGUMENT", 2: "DVO_ERROR_IO", 3: "DVO_ERROR_INVALID_MODEL",
                4: "DVO_ERROR_UNSUPPORTED", 5: "DVO_ERROR_OUT_OF_MEMORY", 6: "DVO_ERROR_BUFFER_TOO_SMALL",
                7: "DVO_ERROR_INTERNAL"}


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


class ArenaInfo(C.Structure):
    _fields_ = [("arena_bytes", C.c_size_t), ("lower_bound_bytes", C.c_size_t), ("persistent_bytes", C.c_size_t),
                ("num_buffers", C.c_int)]


class Image(C.Structure):
    _fields_ = [("data", C.c_void_p), ("width", C.c_int), ("height", C.c_int), ("stride_bytes", C.c_int)]


class FrameResult(C.Structure):
    _fields_ = [
        ("depth", C.POINTER(C.c_float)), ("depth_width", C.c_int), ("depth_height", C.c_int),
        ("depth_stride", C.c_int), ("pose", C.c_float * 16), ("pose6", C.c_float * 6),
        ("is_first_frame", C.c_int), ("frame_index", C.c_uint64),
        ("quality", C.c_float), ("confidence", C.POINTER(C.c_float)), ("pose_confidence", C.c_float),
    ]


class SessionStats(C.Structure):
    _fields_ = [
        ("frames", C.c_uint64), ("encoder_runs", C.c_uint64), ("arena_bytes", C.c_size_t),
        ("lower_bound_bytes", C.c_size_t), ("num_threads", C.c_int),
        ("last_preprocess_ms", C.c_double), ("last_encoder_ms", C.c_double), ("last_decoder_ms", C.c_double),
        ("last_depth_head_ms", C.c_double), ("last_pose_head_ms", C.c_double), ("last_pose_refine_ms", C.c_double),
    ]


def library_candidates() -> list:
    """Where load() looks, in order: $DVO_LIBRARY; the installed library (_install.py, written by
    the CMake install); the build tree ($DVO_BUILD_DIR, default build/ next to python/); the
    system's search path."""
    out = []
    if os.environ.get("DVO_LIBRARY"):
        out.append(os.environ["DVO_LIBRARY"])
    try:
        from ._install import LIBRARY  # type: ignore
        out.append(LIBRARY)
    except ImportError:
        pass
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    build = os.environ.get("DVO_BUILD_DIR", os.path.join(root, "build"))
    out.append(os.path.join(build, "runtime", "dist", "libdvo.so"))
    found = ctypes.util.find_library("dvo")
    if found:
        out.append(found)
    return out


def _prototypes(lib: C.CDLL) -> C.CDLL:
    """Argument and result types of every function used (without them ctypes would pass struct
    pointers and returned structs wrongly)."""
    P, vp = C.POINTER, C.c_void_p
    sigs = {
        "dvo_status_name": (C.c_char_p, [C.c_int]),
        "dvo_last_error": (C.c_char_p, []),
        "dvo_version_string": (C.c_char_p, []),
        "dvo_model_default_options": (ModelOptions, []),
        "dvo_model_open_file_ex": (C.c_int, [C.c_char_p, P(ModelOptions), P(vp)]),
        "dvo_model_open_memory_ex": (C.c_int, [vp, C.c_size_t, P(ModelOptions), P(vp)]),
        "dvo_model_close": (None, [vp]),
        "dvo_model_get_info": (C.c_int, [vp, P(ModelInfo)]),
        "dvo_session_default_options": (SessionOptions, []),
        "dvo_session_arena_size": (C.c_int, [vp, P(SessionOptions), P(ArenaInfo)]),
        "dvo_session_create": (C.c_int, [vp, P(SessionOptions), P(vp)]),
        "dvo_session_destroy": (None, [vp]),
        "dvo_session_reset": (C.c_int, [vp]),
        "dvo_session_push_frame": (C.c_int, [vp, P(Image), P(FrameResult)]),
        "dvo_session_get_stats": (C.c_int, [vp, P(SessionStats)]),
    }
    for name, (res, args) in sigs.items():
        f = getattr(lib, name)
        f.restype, f.argtypes = res, args
    return lib


_LIBRARY: Optional[C.CDLL] = None


def load(path: Optional[str] = None) -> C.CDLL:
    """The runtime library, loaded once (or the one at `path`), with its prototypes set."""
    global _LIBRARY
    if path is None and _LIBRARY is not None:
        return _LIBRARY
    tried = [path] if path else library_candidates()
    errors = []
    for p in tried:
        if not p or (os.sep in p and not os.path.exists(p)):
            errors.append(f"{p}: not found")
            continue
        try:
            lib = _prototypes(C.CDLL(p))
        except OSError as e:
            errors.append(f"{p}: {e}")
            continue
        version = tuple(int(x) for x in lib.dvo_version_string().decode().split(".")[:2])
        if version != ABI_VERSION:
            errors.append(f"{p}: libdvo {'.'.join(map(str, version))}, this package mirrors "
                          f"{'.'.join(map(str, ABI_VERSION))}")
            continue
        if path is None:
            _LIBRARY = lib
        return lib
    raise OSError("cannot load libdvo (set DVO_LIBRARY to its path): " + "; ".join(errors))
