"""Pre-packed Linear weights: the int8 and fp16 layouts of the kernel families, in numpy.

A .dvo 1.1 tensor with `packing` != Reference holds the exact bytes `pack_linear` (kernels/
include/dvo/kernels/linear.h) writes for that (family, weight type), so the runtime uses it in
place (`view_packed_linear`). This module mirrors those layouts for the int8 (I8) and fp16 (F16)
weights of the four SIMD families; the C++ kernels in kernels/x86 and kernels/arm are the
definition, and tests/python/test_quantize.py checks that both agree byte for byte (through
converter/dvo_pack, a CLI over pack_linear). fp32 weights are never pre-packed by the converter:
their layouts belong to the fp32 kernels and the runtime packs them at load.

Layouts (n outputs, k inputs; every section 64-byte aligned, padding is zero):

  x86_avx2 I8     weights [P=ceil(n/16)][G=ceil(k/4)][16][4] int8, then scales [P*16] f32
  x86_vnni I8     weights as x86_avx2, then col_sums [P*16] i32 (sum_k q), then scales [P*16] f32
  arm_neon I8     weights [P=ceil(n/4)][B=ceil(k/16)][4][16] int8, then scales [P*4] f32
  arm_dotprod I8  weights [P=ceil(n/16)][G4=4*ceil(k/16)][16][4] int8, then scales [P*16] f32
  x86_avx2, x86_vnni, arm_neon F16   [P=ceil(n/16)][k][16] half
  arm_dotprod F16 the same, then a 64-byte block holding max|w| as a half (for the fp16-arithmetic
                  kernel's overflow-safe activation scaling)

The numbers are the ones of the C++ files' comments (kernels/x86/avx2_s8.cc, vnni_s8.cc,
avx2_f16.cc, vnni_f16.cc, kernels/arm/neon_s8.cc, dotprod_s8.cc, neon_f16.cc, dotprod_f16.cc).
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

FAMILIES = ("reference", "x86_avx2", "x86_vnni", "arm_neon", "arm_dotprod")
# schema enum dvo.fb.Packing, in the order of kernels::Family
PACKING_ENUM = {name: i for i, name in enumerate(FAMILIES)}
PACKED_DTYPES = ("I8", "F16")


def _align64(n: int) -> int:
    return (n + 63) // 64 * 64


def _ceil(a: int, b: int) -> int:
    return (a + b - 1) // b


def packed_bytes(family: str, dtype: str, n: int, k: int) -> int:
    """Bytes of the packed tensor (what pack_linear writes; packed_linear_bytes in C++)."""
    _check(family, dtype)
    if dtype == "F16":
        body = _align64(_ceil(n, 16) * k * 16 * 2)
        return body + (64 if family == "arm_dotprod" else 0)
    if family in ("x86_avx2", "x86_vnni"):
        p, g = _ceil(n, 16), _ceil(k, 4)
        w = _align64(p * g * 64)
        side = _align64(p * 16 * 4)
        return w + side * (2 if family == "x86_vnni" else 1)
    if family == "arm_neon":
        p, b = _ceil(n, 4), _ceil(k, 16)
        return _align64(p * b * 64) + _align64(p * 4 * 4)
    p, g4 = _ceil(n, 16), 4 * _ceil(k, 16)  # arm_dotprod
    return _align64(p * g4 * 64) + _align64(p * 16 * 4)


def _check(family: str, dtype: str) -> None:
    if family not in FAMILIES or family == "reference":
        raise ValueError(f"packing {family!r}: expected one of {', '.join(FAMILIES[1:])}")
    if dtype not in PACKED_DTYPES:
        raise ValueError(f"packing {family}: dtype {dtype} has no pre-packed layout here (I8 and F16 only)")


def _panels_k4(q: np.ndarray, cols: int, groups: int) -> np.ndarray:
    """[n][k] -> [P][groups][cols][4] (zero padded), P = ceil(n/cols)."""
    n, k = q.shape
    p = _ceil(n, cols)
    buf = np.zeros((p * cols, groups * 4), dtype=q.dtype)
    buf[:n, :k] = q
    return buf.reshape(p, cols, groups, 4).transpose(0, 2, 1, 3)


def pack(family: str, weights: np.ndarray, scales: np.ndarray = None) -> np.ndarray:
    """Row-major weights [n][k] (int8 with per-row scales, or float16) -> packed bytes (uint8)."""
    w = np.asarray(weights)
    if w.ndim != 2:
        raise ValueError(f"pack: weights must be [n][k], got shape {w.shape}")
    n, k = w.shape
    dtype = "I8" if w.dtype == np.int8 else "F16" if w.dtype == np.float16 else None
    if dtype is None:
        raise ValueError(f"pack: weights must be int8 or float16, got {w.dtype}")
    _check(family, dtype)
    out = np.zeros(packed_bytes(family, dtype, n, k), dtype=np.uint8)
    if dtype == "F16":
        p = _ceil(n, 16)
        buf = np.zeros((p * 16, k), dtype="<f2")
        buf[:n] = w
        body = buf.reshape(p, 16, k).transpose(0, 2, 1).tobytes()  # [P][k][16]
        out[:len(body)] = np.frombuffer(body, dtype=np.uint8)
        if family == "arm_dotprod":
            bits = w.astype("<f2").view("<u2") & 0x7FFF
            wmax = np.uint16(bits.max() if bits.size else 0)
            off = _align64(p * k * 32)
            out[off:off + 2] = np.frombuffer(np.array([wmax], dtype="<u2").tobytes(), dtype=np.uint8)
        return out
    if scales is None or np.asarray(scales).shape != (n,):
        raise ValueError(f"pack: int8 weights need {n} scales")
    s = np.asarray(scales, dtype="<f4")
    if family in ("x86_avx2", "x86_vnni", "arm_dotprod"):
        p = _ceil(n, 16)
        g = _ceil(k, 4) if family != "arm_dotprod" else 4 * _ceil(k, 16)
        body = np.ascontiguousarray(_panels_k4(w, 16, g)).view(np.uint8).reshape(-1)
        wbytes = _align64(body.size)
        out[:body.size] = body
        side = _align64(p * 16 * 4)
        off = wbytes
        if family == "x86_vnni":
            cs = np.zeros(p * 16, dtype="<i4")
            cs[:n] = w.astype(np.int64).sum(axis=1)
            out[off:off + cs.nbytes] = np.frombuffer(cs.tobytes(), dtype=np.uint8)
            off += side
        sc = np.zeros(p * 16, dtype="<f4")
        sc[:n] = s
        out[off:off + sc.nbytes] = np.frombuffer(sc.tobytes(), dtype=np.uint8)
        return out
    # arm_neon: [P][B][4][16]
    p, b = _ceil(n, 4), _ceil(k, 16)
    buf = np.zeros((p * 4, b * 16), dtype=np.int8)
    buf[:n, :k] = w
    body = np.ascontiguousarray(buf.reshape(p, 4, b, 16).transpose(0, 2, 1, 3)).view(np.uint8).reshape(-1)
    out[:body.size] = body
    sc = np.zeros(p * 4, dtype="<f4")
    sc[:n] = s
    off = _align64(body.size)
    out[off:off + sc.nbytes] = np.frombuffer(sc.tobytes(), dtype=np.uint8)
    return out


def unpack(family: str, dtype: str, packed: np.ndarray, n: int, k: int) -> Tuple[np.ndarray, np.ndarray]:
    """The inverse of pack: (weights [n][k] int8 or float16, scales [n] or None)."""
    _check(family, dtype)
    raw = np.asarray(packed, dtype=np.uint8).reshape(-1)
    if raw.size != packed_bytes(family, dtype, n, k):
        raise ValueError(f"{family} {dtype} [{n}, {k}]: {raw.size} packed bytes, expected "
                         f"{packed_bytes(family, dtype, n, k)}")
    if dtype == "F16":
        p = _ceil(n, 16)
        body = raw[:p * k * 32].view("<f2").reshape(p, k, 16).transpose(0, 2, 1).reshape(p * 16, k)
        return np.ascontiguousarray(body[:n]).astype(np.float16), None
    if family in ("x86_avx2", "x86_vnni", "arm_dotprod"):
        p = _ceil(n, 16)
        g = _ceil(k, 4) if family != "arm_dotprod" else 4 * _ceil(k, 16)
        body = raw[:p * g * 64].view(np.int8).reshape(p, g, 16, 4).transpose(0, 2, 1, 3).reshape(p * 16, g * 4)
        off = _align64(p * g * 64) + (_align64(p * 64) if family == "x86_vnni" else 0)
        scales = raw[off:off + p * 64].view("<f4")[:n]
        return np.ascontiguousarray(body[:n, :k]), scales.astype(np.float32)
    p, b = _ceil(n, 4), _ceil(k, 16)
    body = raw[:p * b * 64].view(np.int8).reshape(p, b, 4, 16).transpose(0, 2, 1, 3).reshape(p * 4, b * 16)
    off = _align64(p * b * 64)
    scales = raw[off:off + p * 16].view("<f4")[:n]
    return np.ascontiguousarray(body[:n, :k]), scales.astype(np.float32)
