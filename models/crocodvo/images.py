"""Image files for the trainer and every Python tool: one reader, one set of formats, errors
that name the file.

Formats (decoded by Pillow, Debian's python3-pil, except binary PPM/PGM):

| format | read as |
|---|---|
| PNG | 8- and 16-bit grey (16-bit exact: depth maps), grey+alpha, RGB, RGBA, palette, 1/2/4-bit; 16-bit colour at 8 bits (the high byte) |
| JPEG | grey, RGB (CMYK / YCbCr converted to RGB) |
| PPM / PGM / PNM | binary P5 / P6, 8 or 16 bit, read here: the stored samples, never rescaled to the maxval (NYUv2's raw depth); plain P1-P4 through Pillow |
| BMP | grey, RGB, RGBA |
| TIFF | 8- and 16-bit grey, 8-bit colour |

`read_image` gives the stored array (uint8 or uint16, [H, W] or [H, W, C]); `read_rgb` gives
uint8 RGB [H, W, 3] (grey replicated, alpha dropped, 16 bit -> the high byte); `image_size`
reads only the header. A file that is missing, empty, truncated, garbage or of another format
raises `ImageError` with its path and what is wrong. Pixel (u, v) is column u, row v; EXIF
orientation tags are not applied (video frames carry none).

`crocodvo.pngio` stays as the project's PNG writer (synthetic.py, plots) and as a
dependency-free reference decoder (tools/dvo_outputs.py; the tests check Pillow against it).
"""
from __future__ import annotations

import os
from typing import Tuple

import numpy as np

from .errors import ImageError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".pnm", ".bmp", ".tif", ".tiff")
FORMATS_TEXT = "PNG, JPEG, PPM/PGM, BMP or TIFF"
# Pillow's format names -> ours (MPO: the multi-picture JPEG some cameras write)
_PIL_FORMATS = {"PNG": "PNG", "JPEG": "JPEG", "MPO": "JPEG", "PPM": "PPM", "BMP": "BMP", "DIB": "BMP",
                "TIFF": "TIFF"}
_PNM_MAGIC = (b"P5", b"P6")
_OTHER_SIGNATURES = ((b"GIF87a", "GIF"), (b"GIF89a", "GIF"), (b"\x00\x00\x00\x0cjP  ", "JPEG 2000"),
                     (b"8BPS", "Photoshop"), (b"\x00\x00\x01\x00", "ICO"), (b"qoif", "QOI"))


def _pil():
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - scripts/setup.sh installs python3-pil
        raise ImageError("reading images needs Pillow: install Debian's python3-pil (scripts/setup.sh)") from None
    return Image


def _check_file(path: str) -> None:
    if not os.path.exists(path):
        raise ImageError(f"{path}: no such file", path)
    if os.path.isdir(path):
        raise ImageError(f"{path}: is a folder, not an image file", path)
    if os.path.getsize(path) == 0:
        raise ImageError(f"{path}: empty file (0 bytes)", path)


def _unidentified(path: str, detail: str = "") -> ImageError:
    with open(path, "rb") as f:
        head = f.read(16)
    other = next((name for sig, name in _OTHER_SIGNATURES if head.startswith(sig)), None)
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        other = "WebP"
    elif head[4:12] in (b"ftypheic", b"ftypheix", b"ftypmif1", b"ftypavif"):
        other = "HEIF/AVIF"
    if other is not None:
        return ImageError(f"{path}: {other} images are not supported (only {FORMATS_TEXT}); convert the frames, "
                          "e.g. to PNG", path)
    if head.startswith(b"\x89PNG"):
        what = "a PNG signature but a truncated or corrupt header"
    elif head.startswith(b"\xff\xd8"):
        what = "a JPEG start marker but a truncated or corrupt header"
    elif head[:2] in (b"BM",) or head[:4] in (b"II*\x00", b"MM\x00*"):
        what = "a BMP/TIFF signature but a truncated or corrupt header"
    else:
        what = f"not an image (its first bytes {head[:8]!r} are no {FORMATS_TEXT} signature)"
    return ImageError(f"{path}: {what}" + (f" ({detail})" if detail else ""), path)


# ---- binary PPM / PGM -------------------------------------------------------------------------
def _pnm_header(path: str, data: bytes) -> Tuple[int, int, int, int, int]:
    """(width, height, channels, maxval, offset of the samples) of a binary P5 / P6 file."""
    vals, pos = [], 2
    try:
        while len(vals) < 3:
            while data[pos:pos + 1].isspace():
                pos += 1
            if data[pos:pos + 1] == b"#":
                while data[pos:pos + 1] not in (b"\n", b""):
                    pos += 1
                continue
            start = pos
            while data[pos:pos + 1] and not data[pos:pos + 1].isspace():
                pos += 1
            if start == pos:
                raise ValueError("end of file")
            vals.append(int(data[start:pos]))
    except ValueError:
        raise ImageError(f"{path}: truncated or corrupt PPM/PGM header (expected 'P5|P6 width height maxval')",
                         path) from None
    w, h, maxval = vals
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise ImageError(f"{path}: bad PPM/PGM header: {w}x{h}, maxval {maxval}", path)
    return w, h, (3 if data[:2] == b"P6" else 1), maxval, pos + 1  # one whitespace after maxval


def _read_pnm(path: str, data: bytes) -> np.ndarray:
    w, h, c, maxval, pos = _pnm_header(path, data)
    dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
    need = w * h * c * dtype.itemsize
    if len(data) - pos < need:
        raise ImageError(f"{path}: truncated PPM/PGM file ({len(data) - pos} of {need} bytes of samples)", path)
    img = np.frombuffer(data, dtype=dtype, count=w * h * c, offset=pos).reshape(h, w, c)
    img = img.astype(np.uint16 if maxval > 255 else np.uint8)
    return img[:, :, 0] if c == 1 else img


def write_pnm(path: str, img: np.ndarray) -> None:
    """Binary PGM/PPM writer (for fixtures): uint8/uint16, [H, W] or [H, W, 3]."""
    img = np.asarray(img)
    c = 1 if img.ndim == 2 else img.shape[2]
    magic = b"P5" if c == 1 else b"P6"
    maxval = 65535 if img.dtype == np.uint16 else 255
    body = img.astype(">u2").tobytes() if maxval > 255 else img.astype(np.uint8).tobytes()
    with open(path, "wb") as f:
        f.write(magic + f"\n{img.shape[1]} {img.shape[0]}\n{maxval}\n".encode() + body)


# ---- Pillow ----------------------------------------------------------------------------------
def _pil_formats(Image):
    Image.init()  # registers every plugin, so that the names below are known
    return [f for f in _PIL_FORMATS if f in Image.OPEN]


def _open(path: str):
    Image = _pil()
    try:  # only our formats are tried: garbage is not taken for a header-less format (TGA)
        im = Image.open(path, formats=_pil_formats(Image))
    except Image.UnidentifiedImageError:
        raise _unidentified(path) from None
    except (OSError, SyntaxError, ValueError, EOFError) as e:
        raise _unidentified(path, str(e)) from None
    fmt = _PIL_FORMATS.get(im.format or "")
    if fmt is None:
        im.close()
        raise ImageError(f"{path}: {im.format} images are not supported (only {FORMATS_TEXT}); "
                         "convert the frames, e.g. to PNG", path)
    return im, fmt


def _to_array(path: str, im, fmt: str) -> np.ndarray:
    mode = im.mode
    if mode == "1":
        im = im.convert("L")
    elif mode in ("P", "PA"):
        im = im.convert("RGBA" if "transparency" in im.info or mode == "PA" else "RGB")
    elif mode in ("CMYK", "YCbCr", "LAB", "HSV", "RGBX", "RGBa"):
        im = im.convert("RGB")
    elif mode == "La":
        im = im.convert("LA")
    elif mode == "F":
        raise ImageError(f"{path}: 32-bit float {fmt} images are not supported (8- or 16-bit integer images are)", path)
    a = np.asarray(im)
    if a.dtype in (np.int32, np.uint32, np.int64) or mode.startswith("I"):
        if a.size and (a.min() < 0 or a.max() > 65535):
            raise ImageError(f"{path}: 32-bit integer {fmt} image with values beyond 16 bits "
                             f"({int(a.min())}..{int(a.max())}); 8- or 16-bit images are supported", path)
        a = a.astype(np.uint16)
    elif a.dtype == np.bool_:
        a = a.astype(np.uint8) * 255
    elif a.dtype != np.uint8 and a.dtype != np.uint16:
        raise ImageError(f"{path}: {fmt} image of mode {mode} ({a.dtype}) is not supported", path)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    a = np.ascontiguousarray(a)
    return a if a.flags.writeable else a.copy()


def read_image(path: str) -> np.ndarray:
    """The stored array: uint8 or uint16, [H, W] (grey) or [H, W, C] (C = 2, 3, 4)."""
    path = os.fspath(path)
    _check_file(path)
    with open(path, "rb") as f:
        head = f.read(2)
    if head in _PNM_MAGIC:
        with open(path, "rb") as f:
            return _read_pnm(path, f.read())
    im, fmt = _open(path)
    with im:
        try:
            im.load()
        except (OSError, SyntaxError, ValueError, EOFError) as e:
            raise ImageError(f"{path}: truncated or corrupt {fmt} image ({e})", path) from None
        except Exception as e:  # Pillow's DecompressionBombError and decoder oddities
            raise ImageError(f"{path}: cannot decode this {fmt} image ({type(e).__name__}: {e})", path) from None
        return _to_array(path, im, fmt)


def read_rgb(path: str) -> np.ndarray:
    """Any supported image as uint8 RGB [H, W, 3] (grey is replicated, alpha dropped,
    16-bit samples reduced to their high byte)."""
    img = read_image(path)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 2:
        img = np.repeat(img[:, :, :1], 3, axis=2)
    elif img.shape[2] == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img)


def image_size(path: str) -> Tuple[int, int]:
    """(width, height) from the file's header (the pixels are not decoded): a missing, empty,
    garbage or unsupported file raises ImageError here already; a truncated PPM/PGM too."""
    path = os.fspath(path)
    _check_file(path)
    with open(path, "rb") as f:
        head = f.read(2)
    if head in _PNM_MAGIC:
        with open(path, "rb") as f:
            data = f.read(4096)  # the header (comments included) is far shorter
        w, h, c, maxval, pos = _pnm_header(path, data)
        need, have = w * h * c * (2 if maxval > 255 else 1), os.path.getsize(path) - pos
        if have < need:
            raise ImageError(f"{path}: truncated PPM/PGM file ({have} of {need} bytes of samples)", path)
        return w, h
    im, _ = _open(path)
    with im:
        return int(im.size[0]), int(im.size[1])


def is_image_name(name: str) -> bool:
    return name.lower().endswith(IMAGE_EXTENSIONS)
