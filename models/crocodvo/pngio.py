"""Minimal PNG reader/writer (zlib + struct + numpy only).

Writer: 8/16-bit grayscale, RGB and RGBA images, non-interlaced.  Each scanline is
filtered with type 0 (None) by default; `filter_type` may also be 1..4 (Sub, Up, Average,
Paeth) or "adaptive" (per row, the cheapest of None/Sub/Up by the usual minimum sum of
absolute values heuristic; these three decode fast).

Reader (the dependency-free reference: tools/dvo_outputs.py and the tests; the trainer and the
Python tools read images through crocodvo.images): non-interlaced PNGs of colour type 0 (grey),
2 (RGB), 4 (grey+alpha) and 6 (RGBA) at bit depth 8 or 16, any of the five filter types.
Palette images, bit depths below 8, Adam7 interlacing and truncated files are rejected with
ValueError.

Arrays: uint8 or uint16, [H, W] for one channel, [H, W, C] otherwise.  16-bit samples are
big-endian in the file, as the PNG specification requires.
"""
from __future__ import annotations

import os
import struct
import zlib
from typing import Union

import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}
_COLOR_TYPE = {1: 0, 3: 2, 2: 4, 4: 6}

PathLike = Union[str, os.PathLike]


# ---------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------
def _chunk(tag: bytes, data: bytes) -> bytes:
    crc = zlib.crc32(tag + data) & 0xFFFFFFFF
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", crc)


def _paeth_predictor(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    a = a.astype(np.int16)
    b = b.astype(np.int16)
    c = c.astype(np.int16)
    p = a + b - c
    pa = np.abs(p - a)
    pb = np.abs(p - b)
    pc = np.abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c)).astype(np.uint8)


def _filter_all(raw: np.ndarray, bpp: int) -> list:
    """All five filtered versions of `raw` ([H, stride] uint8); entry f is [H, stride]."""
    h, stride = raw.shape
    left = np.zeros_like(raw)
    left[:, bpp:] = raw[:, :-bpp]
    up = np.zeros_like(raw)
    up[1:] = raw[:-1]
    upleft = np.zeros_like(raw)
    upleft[1:, bpp:] = raw[:-1, :-bpp]
    f0 = raw
    f1 = raw - left  # uint8 arithmetic wraps modulo 256, as PNG wants
    f2 = raw - up
    avg = ((left.astype(np.uint16) + up.astype(np.uint16)) >> 1).astype(np.uint8)
    f3 = raw - avg
    f4 = raw - _paeth_predictor(left, up, upleft)
    return [f0, f1, f2, f3, f4]


def encode_png(image: np.ndarray, filter_type: Union[int, str] = 0,
               compress_level: int = 9) -> bytes:
    """Encode a uint8/uint16 array ([H,W], [H,W,1..4]) as PNG bytes."""
    img = np.asarray(image)
    if img.dtype == np.uint8:
        bit_depth = 8
    elif img.dtype == np.uint16:
        bit_depth = 16
    else:
        raise ValueError(f"PNG writer wants uint8 or uint16, got {img.dtype}")
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[2] not in _COLOR_TYPE:
        raise ValueError(f"unsupported image shape {image.shape}")
    h, w, c = img.shape
    if h == 0 or w == 0:
        raise ValueError("empty image")
    color_type = _COLOR_TYPE[c]
    if bit_depth == 16:
        raw = img.astype(">u2").view(np.uint8).reshape(h, w * c * 2)
    else:
        raw = np.ascontiguousarray(img).reshape(h, w * c)
    bpp = c * bit_depth // 8

    if filter_type == "adaptive":
        cands = _filter_all(raw, bpp)[:3]
        # cost: sum of |signed byte|, the heuristic suggested by the PNG specification
        costs = np.stack([np.abs(f.view(np.int8).astype(np.int32)).sum(axis=1) for f in cands])
        choice = np.argmin(costs, axis=0)
        filtered = np.stack(cands)[choice, np.arange(h)]
        ftypes = choice.astype(np.uint8)
    elif filter_type in (0, 1, 2, 3, 4):
        filtered = raw if filter_type == 0 else _filter_all(raw, bpp)[filter_type]
        ftypes = np.full(h, filter_type, dtype=np.uint8)
    else:
        raise ValueError(f"bad filter_type {filter_type!r}")

    body = np.concatenate([ftypes[:, None], filtered], axis=1).tobytes()
    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, color_type, 0, 0, 0)
    return (PNG_SIGNATURE + _chunk(b"IHDR", ihdr)
            + _chunk(b"IDAT", zlib.compress(body, compress_level)) + _chunk(b"IEND", b""))


def write_png(path: PathLike, image: np.ndarray, filter_type: Union[int, str] = 0,
              compress_level: int = 9) -> None:
    data = encode_png(image, filter_type=filter_type, compress_level=compress_level)
    with open(path, "wb") as f:
        f.write(data)


def write_rgb8(path: PathLike, rgb: np.ndarray, **kw) -> None:
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError("write_rgb8 wants uint8 [H, W, 3]")
    write_png(path, rgb, **kw)


def write_gray16(path: PathLike, gray: np.ndarray, **kw) -> None:
    gray = np.asarray(gray)
    if gray.dtype != np.uint16 or gray.ndim != 2:
        raise ValueError("write_gray16 wants uint16 [H, W]")
    write_png(path, gray, **kw)


# ---------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------
def _unfilter(data: bytes, h: int, stride: int, bpp: int) -> np.ndarray:
    if len(data) < h * (stride + 1):
        raise ValueError("truncated PNG image data")
    rows = np.frombuffer(data, dtype=np.uint8, count=h * (stride + 1)).reshape(h, stride + 1)
    ftypes = rows[:, 0]
    filt = rows[:, 1:]
    out = np.empty((h, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.uint8)
    for y in range(h):
        ft = int(ftypes[y])
        line = filt[y]
        if ft == 0:
            cur = line.copy()
        elif ft == 1:  # Sub: running sum along each byte lane, modulo 256
            pad = (-stride) % bpp
            lanes = np.concatenate([line, np.zeros(pad, np.uint8)]).reshape(-1, bpp)
            cur = (np.cumsum(lanes, axis=0, dtype=np.uint64) & 0xFF).astype(np.uint8)
            cur = cur.reshape(-1)[:stride]
        elif ft == 2:  # Up
            cur = line + prev
        elif ft == 3:  # Average: sequential, plain Python over bytes
            cur_b = bytearray(line.tobytes())
            pr = prev.tobytes()
            for i in range(stride):
                a = cur_b[i - bpp] if i >= bpp else 0
                cur_b[i] = (cur_b[i] + ((a + pr[i]) >> 1)) & 0xFF
            cur = np.frombuffer(bytes(cur_b), dtype=np.uint8)
        elif ft == 4:  # Paeth
            cur_b = bytearray(line.tobytes())
            pr = prev.tobytes()
            for i in range(stride):
                if i >= bpp:
                    a = cur_b[i - bpp]
                    c = pr[i - bpp]
                else:
                    a = c = 0
                b = pr[i]
                p = a + b - c
                pa = abs(p - a)
                pb = abs(p - b)
                pc = abs(p - c)
                if pa <= pb and pa <= pc:
                    pred = a
                elif pb <= pc:
                    pred = b
                else:
                    pred = c
                cur_b[i] = (cur_b[i] + pred) & 0xFF
            cur = np.frombuffer(bytes(cur_b), dtype=np.uint8)
        else:
            raise ValueError(f"bad PNG filter type {ft} in row {y}")
        out[y] = cur
        prev = out[y]
    return out


def decode_png(data: bytes) -> np.ndarray:
    """Decode PNG bytes to a uint8/uint16 array ([H,W] or [H,W,C])."""
    if data[:8] != PNG_SIGNATURE:
        raise ValueError("not a PNG file")
    pos = 8
    header = None
    idat = []
    while pos + 8 <= len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        tag = data[pos + 4:pos + 8]
        if pos + 12 + length > len(data):
            raise ValueError(f"truncated PNG: chunk {tag!r} is cut short")
        body = data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length:pos + 12 + length])
        if zlib.crc32(tag + body) & 0xFFFFFFFF != crc:
            raise ValueError(f"CRC mismatch in PNG chunk {tag!r}")
        pos += 12 + length
        if tag == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            break
    if header is None:
        raise ValueError("PNG without IHDR")
    w, h, bit_depth, color_type, comp, filt_method, interlace = header
    if color_type not in _CHANNELS:
        raise ValueError(f"unsupported PNG colour type {color_type}")
    if bit_depth not in (8, 16):
        raise ValueError(f"unsupported PNG bit depth {bit_depth}")
    if comp != 0 or filt_method != 0:
        raise ValueError("unsupported PNG compression/filter method")
    if interlace != 0:
        raise ValueError("interlaced PNGs are not supported")
    c = _CHANNELS[color_type]
    bpp = c * bit_depth // 8
    stride = w * bpp
    try:
        pixels = zlib.decompress(b"".join(idat))
    except zlib.error as e:
        raise ValueError(f"truncated or corrupt PNG image data ({e})") from None
    raw = _unfilter(pixels, h, stride, bpp)
    if bit_depth == 16:
        img = raw.reshape(-1).view(">u2").astype(np.uint16).reshape(h, w, c)
    else:
        img = raw.reshape(h, w, c)
    return img[:, :, 0].copy() if c == 1 else img.copy()


def read_png(path: PathLike) -> np.ndarray:
    """The reference decoder (tools/dvo_outputs.py, the tests); the trainer and the Python
    tools read images through crocodvo.images (Pillow). A bad file: ValueError naming it."""
    with open(path, "rb") as f:
        data = f.read()
    try:
        return decode_png(data)
    except ValueError as e:
        raise ValueError(f"{os.fspath(path)}: {e}") from None
