"""Camera intrinsics files and their checks.

The file (`intrinsics.txt` in a sequence folder, or SC-Depth's `cam.txt`), pinhole, in pixels:

    fx fy cx cy width height     one line; width x height is the resolution the intrinsics are
                                 given at (the frames may have another size with the same
                                 aspect ratio: the intrinsics are scaled to it)
    fx fy cx cy                  one line, at the frames' own resolution
    fx 0 cx                      a 3x3 camera matrix on three lines (or its nine numbers on
    0 fy cy                      one line), at the frames' own resolution; no skew
    0 0 1

Numbers are separated by spaces, tabs or commas ('[', ']' and ';' are ignored, so a printed
numpy matrix reads); '#' starts a comment. Anything else (a 3x4 projection matrix, an OpenCV
XML or YAML calibration, distortion coefficients) is refused with the path, the line and this
form. Pixel (u, v) is the centre of column u, row v.

Plausibility (`check_intrinsics`, for intrinsics a user gives: the file or --intrinsics): every
value finite, 10 <= fx, fy <= 100 x width (below 10 px is most likely normalised intrinsics,
fractions of the image size), the principal point inside the image (0 <= cx <= width,
0 <= cy <= height).
"""
from __future__ import annotations

import math
from typing import List, Optional, Sequence, Tuple

from ..errors import IntrinsicsError

Intrinsics = Tuple[float, float, float, float]  # fx, fy, cx, cy

INTRINSICS_FORM = ("one line 'fx fy cx cy width height' (pixels; width height = the resolution they are "
                   "given at), or 'fx fy cx cy' at the frames' resolution, or a 3x3 camera matrix "
                   "'fx 0 cx / 0 fy cy / 0 0 1' on three lines")
MIN_FOCAL_PX = 10.0
MAX_FOCAL_WIDTHS = 100.0
ASPECT_TOLERANCE = 0.01  # relative: intrinsics at W x H scale to frames of the same aspect ratio


def _parse_rows(path: str) -> List[Tuple[int, List[float]]]:
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise IntrinsicsError(f"{path}: cannot read it ({e.strerror or e})") from None
    text = raw.decode("utf-8", errors="replace")
    if "\x00" in text:
        raise IntrinsicsError(f"{path}: a binary file, not text; expected {INTRINSICS_FORM}")
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        toks = body.translate(str.maketrans(",;[]", "    ")).split()
        if not toks:
            continue
        vals = []
        for t in toks:
            try:
                vals.append(float(t))
            except ValueError:
                hint = ""
                if body.startswith("<"):
                    hint = " (an XML calibration, e.g. OpenCV's: it is not read; copy fx fy cx cy and the image size out of its camera matrix)"
                elif ":" in body or body.startswith("%YAML"):
                    hint = " (a YAML calibration: it is not read; copy fx fy cx cy and the image size out of its camera matrix)"
                raise IntrinsicsError(f"{path}: line {n}: {t!r} is not a number{hint}; expected "
                                      f"{INTRINSICS_FORM}") from None
        rows.append((n, vals))
    if not rows:
        raise IntrinsicsError(f"{path}: empty (no numbers); expected {INTRINSICS_FORM}")
    return rows


def _from_matrix(path: str, line: int, k: Sequence[float]) -> Intrinsics:
    (fx, s, cx, z0, fy, cy, a, b, c) = k
    if z0 != 0.0 or a != 0.0 or b != 0.0 or abs(c - 1.0) > 1e-9:
        raise IntrinsicsError(f"{path}: line {line}: not a camera matrix [[fx 0 cx] [0 fy cy] [0 0 1]] "
                              f"(row 2 starts {z0:g}, row 3 is {a:g} {b:g} {c:g}); expected {INTRINSICS_FORM}")
    if abs(s) > 1e-3 * max(abs(fx), 1.0):
        raise IntrinsicsError(f"{path}: line {line}: the camera matrix has a skew of {s:g}: a pinhole without "
                              f"skew is needed; expected {INTRINSICS_FORM}")
    return fx, fy, cx, cy


def _int_size(path: str, line: int, w: float, h: float) -> Tuple[int, int]:
    if not (math.isfinite(w) and math.isfinite(h)) or w != int(w) or h != int(h) or w < 1 or h < 1:
        raise IntrinsicsError(f"{path}: line {line}: width and height must be positive whole pixel counts, "
                              f"got {w:g} {h:g}; expected {INTRINSICS_FORM}")
    return int(w), int(h)


def load_intrinsics_file(path: str) -> Tuple[Intrinsics, Optional[Tuple[int, int]], str]:
    """read_intrinsics_file plus where the values are ('PATH: line N'), for check_intrinsics."""
    rows = _parse_rows(path)
    counts = [len(v) for _, v in rows]
    line = rows[0][0]
    where = f"{path}: line {line}"
    if len(rows) == 1:
        v = rows[0][1]
        if len(v) == 4:
            return (v[0], v[1], v[2], v[3]), None, where
        if len(v) == 6:
            return (v[0], v[1], v[2], v[3]), _int_size(path, line, v[4], v[5]), where
        if len(v) == 9:
            return _from_matrix(path, line, v), None, where
        raise IntrinsicsError(f"{path}: line {line}: {len(v)} numbers; expected {INTRINSICS_FORM}")
    if counts == [3, 3, 3]:
        return _from_matrix(path, line, [x for _, v in rows for x in v]), None, f"{path}: lines {line}-{rows[-1][0]}"
    what = f"{len(rows)} lines of {'/'.join(str(c) for c in counts)} numbers"
    if counts == [4, 4, 4]:
        what += " (a 3x4 projection matrix? give its fx fy cx cy and the image size)"
    raise IntrinsicsError(f"{path}: lines {rows[0][0]}-{rows[-1][0]}: {what}; expected {INTRINSICS_FORM}")


def read_intrinsics_file(path: str) -> Tuple[Intrinsics, Optional[Tuple[int, int]]]:
    """((fx, fy, cx, cy), (width, height) or None) from a file in the module docstring's form;
    IntrinsicsError with the path, the line and the expected form otherwise. The values are
    not checked here (check_intrinsics, once the resolution is known)."""
    intr, wh, _ = load_intrinsics_file(path)
    return intr, wh


def check_intrinsics(intr: Sequence[float], width: int, height: int, where: str) -> Intrinsics:
    """Refuses values no camera has (module docstring); `where` names the source in the
    message (a path, 'PATH: line N' or '--intrinsics'). Returns them as a float tuple."""
    if len(intr) != 4:
        raise IntrinsicsError(f"{where}: {len(intr)} values; expected fx fy cx cy")
    fx, fy, cx, cy = (float(x) for x in intr)
    bad = [n for n, x in zip(("fx", "fy", "cx", "cy"), (fx, fy, cx, cy)) if not math.isfinite(x)]
    if bad:
        raise IntrinsicsError(f"{where}: {', '.join(bad)} not finite ({fx} {fy} {cx} {cy})")
    normalised = max(abs(fx), abs(fy), abs(cx), abs(cy)) <= 4.0
    for name, f in (("fx", fx), ("fy", fy)):
        if f < MIN_FOCAL_PX:
            hint = (" These look like normalised intrinsics (fractions of the image size): multiply fx and "
                    f"cx by the width ({width}) and fy and cy by the height ({height})." if normalised else "")
            raise IntrinsicsError(f"{where}: {name} = {f:g} is below {MIN_FOCAL_PX:g} pixels, no plausible "
                                  f"camera at {width}x{height}.{hint}")
        if f > MAX_FOCAL_WIDTHS * width:
            raise IntrinsicsError(f"{where}: {name} = {f:g} pixels is above {MAX_FOCAL_WIDTHS:g}x the width "
                                  f"({width}): no plausible camera (intrinsics for a larger resolution? give "
                                  "it as 'fx fy cx cy width height')")
    if not (0.0 <= cx <= width and 0.0 <= cy <= height):
        raise IntrinsicsError(f"{where}: the principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} "
                              "image (intrinsics for another resolution? give it as 'fx fy cx cy width height')")
    return fx, fy, cx, cy


def same_aspect(a: Tuple[int, int], b: Tuple[int, int], tol: float = ASPECT_TOLERANCE) -> bool:
    return abs((a[0] / a[1]) / (b[0] / b[1]) - 1.0) <= tol
