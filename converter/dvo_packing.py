"""Pre-packed weights: the runtime's own packing, reached through libdvo_pack (converter/dvo_pack.cc).

A .dvo 1.1 tensor with `packing` != Reference holds the exact bytes the runtime's kernels of that
family read in place: any layer weight (Linear layers, the patch embedding and 1x1 convolutions as
[n][k] matrices; k x k convolutions as OHWI, input channels padded to the family's group), in
fp32, fp16 or int8. Norms, biases, positional tables and transposed convolutions are always plain.
The layouts are written once, in C++ (kernels/internal/layouts.h); this module only calls them, so the converter and the runtime cannot disagree about a byte. The library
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
from typing import Optional, Sequence, Tuple

import numpy as np

from dvo.fb import Packing as _Packing

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(_HERE)


def _snake(camel: str) -> str:
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", camel).lower()


# schema enum dvo.fb.Packing, in its order (= kernels::Family): "reference", "x86_avx2", ...
PACKING_ENUM = {_snake(name): value for name, value in vars(_Packing.Packing).items() if not name.startswith("_")}
FAMILIES = tuple(sorted(PACKING_ENUM, key=PACKING_ENUM.get))
# The dtypes a packed tensor can have: every layer weight's.
PACKED_DTYPES = ("I8", "F16", "F32")
_WEIGHT_TYPE = {"F32": 0, "F16": 1, "I8": 2}  # kernels::WeightType

_NP_DTYPE = {"I8": np.int8, "F16": np.float16, "F32": np.float32}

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
        lib.dvo_pack_family_here.restype = C.c_int
        lib.dvo_pack_conv_bytes.restype = C.c_size_t
        lib.dvo_pack_conv_bytes.argtypes = [C.c_int] * 5
        lib.dvo_pack_conv.restype = C.c_int
        lib.dvo_pack_conv.argtypes = [C.c_int, C.c_int, C.c_void_p, C.c_void_p, C.c_int, C.c_int, C.c_int,
                                      C.c_void_p, C.c_size_t]
        lib.dvo_unpack_conv.restype = C.c_int
        lib.dvo_unpack_conv.argtypes = [C.c_int, C.c_int, C.c_void_p, C.c_size_t, C.c_int, C.c_int, C.c_int,
                                        C.c_void_p, C.c_void_p]
        lib.dvo_unpack.restype = C.c_int
        lib.dvo_unpack.argtypes = [C.c_int, C.c_int, C.c_void_p, C.c_size_t, C.c_int, C.c_int, C.c_void_p,
                                   C.c_void_p]
        _lib = lib
    return _lib


def library_families() -> Tuple[str, ...]:
    """The family names libdvo_pack knows, in enum order (equal to FAMILIES: tested)."""
    lib = _library()
    return tuple(lib.dvo_pack_family_name(i).decode() for i in range(lib.dvo_pack_num_families()))


def family_here() -> str:
    """The family the runtime picks by default here: $DVO_KERNELS when it names one, else the
    fastest this machine runs (the runtime's rule, docs/API.md)."""
    chosen = os.environ.get("DVO_KERNELS", "")
    return chosen if chosen in FAMILIES else FAMILIES[_library().dvo_pack_family_here()]


# The DPT head's transposed convolutions, which the runtime binds by these names (weights.cc) and
# reads as stored: never packed.
TRANSPOSED_CONVS = ("depth_head.act_postprocess.0.1.weight", "depth_head.act_postprocess.1.1.weight")


def layer_kind(name: str, shape: Sequence[int]) -> Optional[str]:
    """How the runtime reads a tensor: "conv" for a k x k convolution (OHWI, k > 1), "linear" for
    the other layer weights (Linear [n][k]; the patch embedding and 1x1 convolutions are Linear
    layers to it), None for what is never packed (norms, biases, tables, transposed convolutions)."""
    shape = tuple(int(v) for v in shape)
    if not name.endswith(".weight") or len(shape) < 2 or name in TRANSPOSED_CONVS:
        return None
    if len(shape) == 4 and shape[1] == shape[2] > 1 and not name.startswith("patch_embed."):
        return "conv"
    return "linear"


def repacked_at_open(name: str, shape: Sequence[int], dtype: str, packing: str, family: str) -> bool:
    """Whether a runtime of `family` packs this tensor into its heap when the file opens (False:
    it reads the tensor in place from the file)."""
    kind = layer_kind(name, shape)
    if kind is None or packing == family:
        return False
    if packing != "reference":
        return True   # packed for another family: unpacked, then packed for this one
    if family == "reference":
        return False
    return not (kind == "conv" and conv_packed_bytes(family, dtype, shape[0], shape[1], shape[3]) == 0)


def _check(family: str, dtype: str) -> None:
    if family not in FAMILIES or family == "reference":
        raise ValueError(f"packing {family!r}: expected one of {', '.join(FAMILIES[1:])}")
    if dtype not in PACKED_DTYPES:
        raise ValueError(f"packing {family}: dtype {dtype} has no pre-packed layout (I8, F16 and F32 only)")


def packed_bytes(family: str, dtype: str, n: int, k: int) -> int:
    """Bytes of the packed tensor [n][k] (the runtime's file_linear_bytes)."""
    _check(family, dtype)
    return int(_library().dvo_pack_bytes(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], int(n), int(k)))


def pack(family: str, weights: np.ndarray, scales: Optional[np.ndarray] = None) -> np.ndarray:
    """Row-major weights [n][k] (int8 with per-row scales, float16 or float32) -> packed bytes (uint8)."""
    w = np.asarray(weights)
    if w.ndim != 2:
        raise ValueError(f"pack: weights must be [n][k], got shape {w.shape}")
    n, k = w.shape
    dtype, w, s = _weights_and_scales(family, w, scales, n, "pack")
    out = np.zeros(packed_bytes(family, dtype, n, k), dtype=np.uint8)
    rc = _library().dvo_pack(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], w.ctypes.data,
                             None if s is None else s.ctypes.data, n, k, out.ctypes.data, out.size)
    if rc != 0:
        raise ValueError(f"pack {family} {dtype} [{n}, {k}]: refused by libdvo_pack")
    return out


def _weights_and_scales(family: str, w: np.ndarray, scales, n: int, what: str):
    dtype = {np.dtype(np.int8): "I8", np.dtype(np.float16): "F16", np.dtype(np.float32): "F32"}.get(w.dtype)
    if dtype is None:
        raise ValueError(f"{what}: weights must be int8, float16 or float32, got {w.dtype}")
    _check(family, dtype)
    w = np.ascontiguousarray(w, dtype=w.dtype.newbyteorder("<"))
    s = None
    if dtype == "I8":
        if scales is None or np.asarray(scales).shape != (n,):
            raise ValueError(f"{what}: int8 weights need {n} scales")
        s = np.ascontiguousarray(scales, dtype="<f4")
    return dtype, w, s


def unpack(family: str, dtype: str, packed: np.ndarray, n: int, k: int) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """The inverse of pack: (weights [n][k] int8, float16 or float32, scales [n] or None)."""
    _check(family, dtype)
    raw = np.ascontiguousarray(np.asarray(packed, dtype=np.uint8).reshape(-1))
    want = packed_bytes(family, dtype, n, k)
    if raw.size != want:
        raise ValueError(f"{family} {dtype} [{n}, {k}]: {raw.size} packed bytes, expected {want}")
    w = np.zeros((n, k), dtype=_NP_DTYPE[dtype])
    scales = np.zeros(n, dtype=np.float32) if dtype == "I8" else None
    rc = _library().dvo_unpack(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], raw.ctypes.data, raw.size, n, k,
                               w.ctypes.data, None if scales is None else scales.ctypes.data)
    if rc != 0:
        raise ValueError(f"unpack {family} {dtype} [{n}, {k}]: refused by libdvo_pack")
    return w, scales


# ---- k x k convolutions, OHWI [out_c][kernel][kernel][in_c] ----------------------------------

def conv_packed_bytes(family: str, dtype: str, out_c: int, kernel: int, in_c: int) -> int:
    """Bytes of the convolution packed for `family`; 0 when the family reads convolutions of this
    dtype in the reference layout (arm_neon / arm_dotprod int8: such a file keeps them plain)."""
    _check(family, dtype)
    return int(_library().dvo_pack_conv_bytes(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], int(out_c), int(kernel),
                                             int(in_c)))


def pack_conv(family: str, weights: np.ndarray, scales: Optional[np.ndarray] = None) -> np.ndarray:
    """OHWI weights (int8 with per-output-channel scales, float16 or float32) -> packed bytes."""
    w = np.asarray(weights)
    if w.ndim != 4 or w.shape[1] != w.shape[2]:
        raise ValueError(f"pack_conv: weights must be OHWI [out_c][k][k][in_c], got shape {w.shape}")
    out_c, kernel, _, in_c = w.shape
    dtype, w, s = _weights_and_scales(family, w, scales, out_c, "pack_conv")
    size = conv_packed_bytes(family, dtype, out_c, kernel, in_c)
    if size == 0:
        raise ValueError(f"pack_conv: {family} keeps {dtype} convolutions in the reference layout")
    out = np.zeros(size, dtype=np.uint8)
    rc = _library().dvo_pack_conv(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], w.ctypes.data,
                                  None if s is None else s.ctypes.data, out_c, kernel, in_c, out.ctypes.data, out.size)
    if rc != 0:
        raise ValueError(f"pack_conv {family} {dtype} {list(w.shape)}: refused by libdvo_pack")
    return out


def unpack_conv(family: str, dtype: str, packed: np.ndarray, shape: Sequence[int]):
    """The inverse of pack_conv: (OHWI weights of `shape`, scales [out_c] or None)."""
    _check(family, dtype)
    out_c, kernel, _, in_c = (int(v) for v in shape)
    raw = np.ascontiguousarray(np.asarray(packed, dtype=np.uint8).reshape(-1))
    want = conv_packed_bytes(family, dtype, out_c, kernel, in_c)
    if want == 0 or raw.size != want:
        raise ValueError(f"{family} {dtype} conv {list(shape)}: {raw.size} packed bytes, expected {want}")
    w = np.zeros((out_c, kernel, kernel, in_c), dtype=_NP_DTYPE[dtype])
    scales = np.zeros(out_c, dtype=np.float32) if dtype == "I8" else None
    rc = _library().dvo_unpack_conv(PACKING_ENUM[family], _WEIGHT_TYPE[dtype], raw.ctypes.data, raw.size, out_c,
                                    kernel, in_c, w.ctypes.data, None if scales is None else scales.ctypes.data)
    if rc != 0:
        raise ValueError(f"unpack_conv {family} {dtype} {list(shape)}: refused by libdvo_pack")
    return w, scales


# ---- any layer weight, by name and stored shape ----------------------------------------------

def tensor_packed_bytes(family: str, dtype: str, name: str, shape: Sequence[int]) -> int:
    """Bytes of the layer weight `name` (stored shape) packed for `family` (0: kept plain)."""
    shape = tuple(int(v) for v in shape)
    if layer_kind(name, shape) == "conv":
        return conv_packed_bytes(family, dtype, shape[0], shape[1], shape[3])
    k = int(np.prod(shape[1:], dtype=np.int64)) if len(shape) > 1 else 1
    return packed_bytes(family, dtype, shape[0], k)


def pack_tensor(family: str, name: str, weights: np.ndarray, scales: Optional[np.ndarray] = None):
    """Packed bytes of a layer weight in its stored layout, or None when `family` keeps it plain."""
    w = np.asarray(weights)
    if layer_kind(name, w.shape) is None:
        raise ValueError(f"pack_tensor: {name!r} {list(w.shape)} is not a layer weight the runtime can read packed")
    if layer_kind(name, w.shape) == "conv":
        dtype = {np.dtype(np.int8): "I8", np.dtype(np.float16): "F16"}.get(w.dtype, "F32")
        if conv_packed_bytes(family, dtype, w.shape[0], w.shape[1], w.shape[3]) == 0:
            return None
        return pack_conv(family, w, scales)
    return pack(family, w.reshape(w.shape[0], -1), scales)


def unpack_tensor(family: str, dtype: str, name: str, shape: Sequence[int], packed: np.ndarray):
    """The inverse of pack_tensor: (weights of `shape`, scales or None)."""
    shape = tuple(int(v) for v in shape)
    if layer_kind(name, shape) == "conv":
        return unpack_conv(family, dtype, packed, shape)
    w, scales = unpack(family, dtype, packed, shape[0], int(np.prod(shape[1:], dtype=np.int64)))
    return w.reshape(shape), scales
