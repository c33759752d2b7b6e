"""Pre-packed weights: the runtime's own packing, reached through libdvo_pack (converter/dvo_pack.cc).

A .dvo 1.1 tensor with `packing` != Reference holds the exact bytes the runtime's kernels of that
family read in place. Those layouts are written once, in C++ (kernels/internal/layouts.h); this
module only calls them, so the converter and the runtime cannot disagree about a byte. The library
packs for any family on any machine (an x86-64 host pre-packs files for arm_dotprod).

The family names and their enum values come from the schema (dvo.fb.Packing), and the library
reports the same list (tests/python/test_quantize.py checks both). The library is found at
$DVO_PACK_LIBRARY, else build/converter/libdvo_pack.so under $DVO_BUILD_DIR or the repository's
build/ (bash scripts/build.sh makes it); it is only needed to write or read a packed tensor.
"""
from __future__ import annotations

import ctypes as C
import os
import re
from typing import Optional, Tuple

import numpy as np

from dvo.fb import Packing as _Packing

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(_HERE)


def _snake(camel: str) -> str:
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", camel).lower()


# schema enum dvo.fb.Packing, in its order (= kernels::Family): "reference", "x86_avx2", ...
PACKING_ENUM = {_snake(name): value for name, value in vars(_Packing.Packing).items() if not name.startswith("_")}
FAMILIES = tuple(sorted(PACKING_ENUM, key=PACKING_ENUM.get))
# What the converter pre-packs: int8 and fp16 Linear weights (fp32 ones are packed at load).
PACKED_DTYPES = ("I8", "F16")
_WEIGHT_TYPE = {"F32": 0, "F16": 1, "I8": 2}  # kernels::WeightType

_lib = None


class PackingLibraryMissing(RuntimeError):
    pass


def library_path() -> str:
    explicit = os.environ.get("DVO_PACK_LIBRARY")
    if explicit:
        return explicit
    build = os.environ.get("DVO_BUILD_DIR", os.path.join(_ROOT, "build"))
    return os.path.join(build, "converter", "libdvo_pack.so")


def _library():
    global _lib
    if _lib is None:
        path = library_path()
        if not os.path.exists(path):
            raise PackingLibraryMissing(
                f"packed tensors need {path} (the runtime's packing): run `bash scripts/build.sh`, or set "
                f"DVO_PACK_LIBRARY to libdvo_pack.so")
        lib = C.CDLL(path)
        lib.dvo_pack_num_families.restype = C.c_int
        lib.dvo_pack_family_name.restype = C.c_char_p
        lib.dvo_pack_family_name.argtypes = [C.c_int]
        lib.dvo_pack_bytes.restype = C.c_size_t
        lib.dvo_pack_bytes.argtypes = [C.c_int, C.c_int, C.c_int, C.c_int]
        lib.dvo_pack.restype = C.c_int
        lib.dvo_pack.argtypes = [C.c_int, C.c_int, C.c_void_p, C.c_void_p, C.c_int, C.c_int, C.c_void_p, C.c_size_t]
        lib.dvo_unpack.restype = C.c_int
        lib.dvo_unpack.argtypes = [C.c_int, C.c_int, C.c_void_p, C.c_size_t, C.c_int, C.c_int, C.c_void_p,
                                   C.c_void_p]
        _lib = lib
    return _lib


def library_families() -> Tuple[str, ...]:
    """The family names libdvo_pack knows, in enum order (equal to FAMILIES: tested)."""
    lib = _library()
    return tuple(lib.dvo_pack_family_name(i).decode() for i in range(lib.dvo_pack_num_families()))


def _check(family: str, dtype: str) -> None:
    if family not in FAMILIES or family == "reference":
        raise ValueError(f"packing {family!r}: expected one of {', '.join(FAMILIES[1:])}")
    if dtype not in PACKED_DTYPES:
        raise ValueError(f"packing {family}: dtype {dtype} has no pre-packed layout here (I8 and F16 only)")


def packed_bytes(family: str, dtype: str, n: int, k: int) -> int:
    """Bytes of the packed tensor [n][k] (the runtime's file_linear_bytes)."""
    _check(family, dtype)
    return int(_library().dvo_pack_bytes(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], int(n), int(k)))


def pack(family: str, weights: np.ndarray, scales: Optional[np.ndarray] = None) -> np.ndarray:
    """Row-major weights [n][k] (int8 with per-row scales, or float16) -> packed bytes (uint8)."""
    w = np.asarray(weights)
    if w.ndim != 2:
        raise ValueError(f"pack: weights must be [n][k], got shape {w.shape}")
    n, k = w.shape
    dtype = "I8" if w.dtype == np.int8 else "F16" if w.dtype == np.float16 else None
    if dtype is None:
        raise ValueError(f"pack: weights must be int8 or float16, got {w.dtype}")
    _check(family, dtype)
    w = np.ascontiguousarray(w.astype("<f2") if dtype == "F16" else w)
    s = None
    if dtype == "I8":
        if scales is None or np.asarray(scales).shape != (n,):
            raise ValueError(f"pack: int8 weights need {n} scales")
        s = np.ascontiguousarray(scales, dtype="<f4")
    out = np.zeros(packed_bytes(family, dtype, n, k), dtype=np.uint8)
    rc = _library().dvo_pack(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], w.ctypes.data,
                             None if s is None else s.ctypes.data, n, k, out.ctypes.data, out.size)
    if rc != 0:
        raise ValueError(f"pack {family} {dtype} [{n}, {k}]: refused by libdvo_pack")
    return out


def unpack(family: str, dtype: str, packed: np.ndarray, n: int, k: int) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """The inverse of pack: (weights [n][k] int8 or float16, scales [n] or None)."""
    _check(family, dtype)
    raw = np.ascontiguousarray(np.asarray(packed, dtype=np.uint8).reshape(-1))
    want = packed_bytes(family, dtype, n, k)
    if raw.size != want:
        raise ValueError(f"{family} {dtype} [{n}, {k}]: {raw.size} packed bytes, expected {want}")
    w = np.zeros((n, k), dtype=np.int8 if dtype == "I8" else np.float16)
    scales = np.zeros(n, dtype=np.float32) if dtype == "I8" else None
    rc = _library().dvo_unpack(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], raw.ctypes.data, raw.size, n, k,
                               w.ctypes.data, None if scales is None else scales.ctypes.data)
    if rc != 0:
        raise ValueError(f"unpack {family} {dtype} [{n}, {k}]: refused by libdvo_pack")
    return w, scales
