"""Deterministic synthetic RGB-D video of a textured room, for depth + odometry tests.

A vectorised numpy ray-caster: a rectangular room (floor, ceiling, four walls) with a few
axis-aligned boxes, procedural textures (checker, stripes, value noise, bricks, tiles,
each with fine detail noise so a photometric loss has gradients), Lambert shading from a
point light with hard shadows from the static boxes, plus ambient light, and an optional
per-frame global brightness change.  A pinhole camera walks a smooth seeded loop inside
the room with small yaw/pitch/roll oscillations and head bob.  Optionally one box moves
on its own path (the dynamic case).

Conventions
-----------
* Camera: OpenCV, x right, y down, z forward.  World: y is down as well (floor at
  y = room_max[1], ceiling at y = room_min[1]).
* Poses are camera-to-world 4x4 matrices T_world_cam: X_world = R @ X_cam + t.
* Pixel (u, v) (integer column, row) is the centre of that pixel; its ray is
  ((u - cx) / fx, (v - cy) / fy, 1) in the camera frame.  `intrinsics_from_fov` puts the
  principal point at the image centre, cx = (W - 1) / 2, cy = (H - 1) / 2, and fov_deg is
  the horizontal field of view; fy = fx (square pixels).
* Depth is the z coordinate in the camera frame (distance along the optical axis), in
  metres, not the distance along the ray.
* Everything is a pure function of the seed (numpy Generator), so the same seed gives
  identical bytes on disk.

Output of `generate_sequence` (TUM RGB-D layout):
    rgb/{ts:.6f}.png     8-bit RGB
    depth/{ts:.6f}.png   16-bit grey, depth [m] * 5000, 0 = invalid
    rgb.txt, depth.txt   '# ...' header lines, then 'timestamp filename'
    groundtruth.txt      '# ...' header lines, then 'timestamp tx ty tz qx qy qz qw'
                         (camera-to-world, Hamilton quaternion, qw >= 0)
    intrinsics.txt       one line 'fx fy cx cy width height'
Timestamps are i / 30 s, i = 0 .. num_frames - 1.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

try:  # package import (models/ on sys.path) or a plain import next to pngio.py
    from . import pngio
    from .images import read_image  # Pillow (crocodvo.images); pngio writes
except ImportError:  # pragma: no cover
    import pngio  # type: ignore
    read_image = pngio.read_png

FPS = 30.0
DEPTH_SCALE = 5000.0  # TUM: 16-bit value = depth [m] * 5000
PATTERNS = ("checker", "stripes", "noise", "bricks", "tiles")

# surface ids of the room faces; boxes follow from 6 on, the moving box is last
ROOM_X_MIN, ROOM_X_MAX, ROOM_CEILING, ROOM_FLOOR, ROOM_Z_MIN, ROOM_Z_MAX = range(6)
NUM_ROOM_SURFACES = 6


# ---------------------------------------------------------------------------------------
# scene description
# ---------------------------------------------------------------------------------------
@dataclass
class Material:
    pattern: str               # one of PATTERNS
    color_a: np.ndarray        # (3,) linear RGB albedo
    color_b: np.ndarray        # (3,) linear RGB albedo
    scale: float               # main period of the pattern [m]
    angle: float               # rotation of the pattern in its (u, v) plane [rad]
    detail: float              # amplitude of the multiplicative fine noise
    hash_seed: int             # seeds the integer hash behind value noise / per-cell colour


@dataclass
class Box:
    bmin: np.ndarray           # (3,)
    bmax: np.ndarray           # (3,)


@dataclass
class MovingBox:
    half: np.ndarray           # (3,) half extents
    center0: np.ndarray        # (3,) centre at the middle of its oscillation
    amplitude: np.ndarray      # (3,) per-axis sinusoid amplitude [m]
    freq: np.ndarray           # (3,) per-axis frequency [Hz]
    phase: np.ndarray          # (3,) per-axis phase [rad]

    def center(self, t: float) -> np.ndarray:
        return self.center0 + self.amplitude * np.sin(2 * np.pi * self.freq * t + self.phase)

    def bounds(self, t: float) -> Tuple[np.ndarray, np.ndarray]:
        c = self.center(t)
        return c - self.half, c + self.half


@dataclass
class Trajectory:
    """Elliptic walking loop in the x-z plane plus small oscillations."""
    center: np.ndarray         # (2,) ellipse centre (x, z)
    radii: np.ndarray          # (2,) semi-axes (along x, along z)
    omega: float               # signed angular rate of the loop parameter [rad/s]
    phase0: float              # loop parameter at t = 0
    height: float              # camera y (remember y is down)
    bob_amp: float
    bob_freq: float
    bob_phase: float
    sway_amp: float
    sway_freq: float
    sway_phase: float
    yaw_amp: float
    yaw_freq: float
    yaw_phase: float
    pitch_bias: float
    pitch_amp: float
    pitch_freq: float
    pitch_phase: float
    roll_amp: float
    roll_freq: float
    roll_phase: float


@dataclass
class Scene:
    seed: int
    room_min: np.ndarray                     # (3,)
    room_max: np.ndarray                     # (3,)
    boxes: List[Box]
    materials: List[Material]                # one per surface id
    light_pos: np.ndarray                    # (3,)
    light_intensity: float
    light_falloff: float                     # distance [m] where the light drops to 1/2
    ambient: float
    trajectory: Trajectory
    moving: Optional[MovingBox] = None
    brightness_amp: float = 0.0              # relative amplitude of the global gain
    brightness_freq: float = 0.5
    brightness_phase: float = 0.0

    @property
    def num_surfaces(self) -> int:
        return NUM_ROOM_SURFACES + len(self.boxes) + (1 if self.moving is not None else 0)

    @property
    def moving_id(self) -> int:
        """Surface id of the moving box (-1 when there is none)."""
        return NUM_ROOM_SURFACES + len(self.boxes) if self.moving is not None else -1

    def gain(self, t: float) -> float:
        return 1.0 + self.brightness_amp * math.sin(2 * math.pi * self.brightness_freq * t
                                                    + self.brightness_phase)


def _make_material(rng: np.random.Generator, pattern: Optional[str] = None) -> Material:
    if pattern is None:
        pattern = PATTERNS[int(rng.integers(len(PATTERNS)))]
    hue_a = rng.random(3)
    base = 0.25 + 0.55 * rng.random()
    color_a = base * (0.55 + 0.45 * hue_a / max(hue_a.max(), 1e-6))
    # second colour: clearly darker or lighter than the first, with its own tint
    hue_b = rng.random(3)
    contrast = 0.35 + 0.35 * rng.random()
    sign = -1.0 if base > 0.5 else 1.0
    color_b = np.clip(color_a * (1.0 + sign * contrast) * (0.8 + 0.4 * hue_b), 0.03, 0.95)
    scale = {
        "checker": rng.uniform(0.15, 0.35),
        "stripes": rng.uniform(0.08, 0.25),
        "noise": rng.uniform(0.3, 0.8),
        "bricks": rng.uniform(0.2, 0.32),
        "tiles": rng.uniform(0.25, 0.5),
    }[pattern]
    angle = rng.uniform(0, np.pi) if pattern == "stripes" else 0.0
    detail = rng.uniform(0.25, 0.45)
    hash_seed = int(rng.integers(0, 2**62))
    return Material(pattern, color_a, color_b, float(scale), float(angle), float(detail),
                    hash_seed)


def make_scene(seed: int, moving_object: bool = False, brightness_change: float = 0.0,
               num_boxes: Optional[int] = None) -> Scene:
    """Random but seeded room, boxes, materials, light and camera loop.

    brightness_change: relative amplitude of a sinusoidal global gain (0 = constant).
    """
    rng = np.random.default_rng(seed)
    half_x = rng.uniform(2.3, 2.7)
    half_z = rng.uniform(3.7, 4.3)
    floor_y = rng.uniform(1.4, 1.6)
    ceil_y = -rng.uniform(1.0, 1.3)
    room_min = np.array([-half_x, ceil_y, -half_z])
    room_max = np.array([half_x, floor_y, half_z])

    # camera loop: the camera stays within an ellipse of radii (a, b) + sway around the
    # origin; everything static keeps a margin of >= 0.5 m from it
    a = rng.uniform(1.0, 1.2)
    b = rng.uniform(2.0, 2.4)
    speed = rng.uniform(0.5, 0.8)
    direction = 1.0 if rng.random() < 0.5 else -1.0
    side = 1.0 if rng.random() < 0.5 else -1.0
    traj = Trajectory(
        center=np.zeros(2), radii=np.array([a, b]),
        omega=direction * speed / (0.5 * (a + b)),
        phase0=side * np.pi / 2 + rng.uniform(-0.6, 0.6),
        height=rng.uniform(-0.1, 0.1),
        bob_amp=rng.uniform(0.01, 0.025), bob_freq=rng.uniform(1.6, 2.0),
        bob_phase=rng.uniform(0, 2 * np.pi),
        sway_amp=rng.uniform(0.02, 0.05), sway_freq=rng.uniform(0.3, 0.6),
        sway_phase=rng.uniform(0, 2 * np.pi),
        yaw_amp=np.deg2rad(rng.uniform(3, 8)), yaw_freq=rng.uniform(0.3, 0.7),
        yaw_phase=rng.uniform(0, 2 * np.pi),
        pitch_bias=np.deg2rad(rng.uniform(-8, 3)),
        pitch_amp=np.deg2rad(rng.uniform(2, 5)), pitch_freq=rng.uniform(0.4, 0.8),
        pitch_phase=rng.uniform(0, 2 * np.pi),
        roll_amp=np.deg2rad(rng.uniform(0.5, 2)), roll_freq=rng.uniform(0.3, 0.7),
        roll_phase=rng.uniform(0, 2 * np.pi),
    )

    boxes: List[Box] = []
    # a central box inside the loop
    hx, hz = rng.uniform(0.25, 0.4), rng.uniform(0.4, 0.8)
    hgt = rng.uniform(0.5, 1.2)
    c = np.array([rng.uniform(-0.1, 0.1), 0.0, rng.uniform(-0.2, 0.2)])
    boxes.append(Box(np.array([c[0] - hx, floor_y - hgt, c[2] - hz]),
                     np.array([c[0] + hx, floor_y, c[2] + hz])))
    n_extra = int(rng.integers(3, 6)) if num_boxes is None else max(0, num_boxes - 1)
    for _ in range(n_extra):
        kind = rng.random()
        if kind < 0.6:  # against a side wall
            sx = 1.0 if rng.random() < 0.5 else -1.0
            depth = rng.uniform(0.3, 0.6)
            zc = rng.uniform(-half_z + 0.5, half_z - 0.5)
            hzb = rng.uniform(0.2, 0.5)
            x0, x1 = sorted([sx * half_x, sx * (half_x - depth)])
            z0, z1 = zc - hzb, zc + hzb
        else:  # against an end wall
            sz = 1.0 if rng.random() < 0.5 else -1.0
            depth = rng.uniform(0.3, 0.6)
            xc = rng.uniform(-half_x + 0.5, half_x - 0.5)
            hxb = rng.uniform(0.2, 0.6)
            x0, x1 = xc - hxb, xc + hxb
            z0, z1 = sorted([sz * half_z, sz * (half_z - depth)])
        if rng.random() < 0.7:  # standing on the floor
            y1 = floor_y
            y0 = floor_y - rng.uniform(0.4, 1.6)
        else:  # a shelf on the wall
            y0 = rng.uniform(-0.4, 0.4)
            y1 = y0 + rng.uniform(0.1, 0.3)
        boxes.append(Box(np.array([x0, y0, z0]), np.array([x1, y1, z1])))

    materials = [
        _make_material(rng, ["bricks", "stripes", "noise"][int(rng.integers(3))]),  # x-
        _make_material(rng, ["bricks", "stripes", "noise"][int(rng.integers(3))]),  # x+
        _make_material(rng, ["noise", "tiles"][int(rng.integers(2))]),              # ceiling
        _make_material(rng, ["checker", "tiles"][int(rng.integers(2))]),            # floor
        _make_material(rng, ["bricks", "stripes", "noise"][int(rng.integers(3))]),  # z-
        _make_material(rng, ["bricks", "stripes", "noise"][int(rng.integers(3))]),  # z+
    ]
    materials += [_make_material(rng) for _ in boxes]

    light_pos = np.array([rng.uniform(-1.0, 1.0), ceil_y + rng.uniform(0.25, 0.4),
                          rng.uniform(-2.0, 2.0)])
    scene = Scene(seed=seed, room_min=room_min, room_max=room_max, boxes=boxes,
                  materials=materials, light_pos=light_pos,
                  light_intensity=rng.uniform(1.6, 2.0), light_falloff=rng.uniform(2.5, 3.5),
                  ambient=rng.uniform(0.3, 0.4), trajectory=traj,
                  brightness_amp=float(brightness_change),
                  brightness_freq=rng.uniform(0.3, 0.8),
                  brightness_phase=rng.uniform(0, 2 * np.pi))

    # the moving box: drawn last so the static part of the scene does not depend on it
    mrng = np.random.default_rng([seed, 1])
    if moving_object:
        fwd = camera_pose(scene, 0.0)[:3, 2]
        sz = 1.0 if fwd[2] >= 0 else -1.0
        half = mrng.uniform(0.18, 0.28, size=3)
        center0 = np.array([0.0, floor_y - half[1] - mrng.uniform(0.5, 0.9), sz * 3.0])
        amplitude = np.array([mrng.uniform(0.8, 1.2), mrng.uniform(0.05, 0.15), 0.0])
        freq = np.array([mrng.uniform(0.25, 0.4), mrng.uniform(0.6, 1.0), 0.0])
        phase = mrng.uniform(0, 2 * np.pi, size=3)
        phase[2] = 0.0
        scene.moving = MovingBox(half, center0, amplitude, freq, phase)
        scene.materials.append(_make_material(mrng, ["checker", "stripes"][int(mrng.integers(2))]))
    return scene


# ---------------------------------------------------------------------------------------
# camera
# ---------------------------------------------------------------------------------------
def intrinsics_from_fov(width: int, height: int, fov_deg: float = 70.0
                        ) -> Tuple[float, float, float, float]:
    """(fx, fy, cx, cy) for a horizontal field of view; square pixels, centred."""
    fx = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    return fx, fx, (width - 1) / 2.0, (height - 1) / 2.0


def intrinsics_matrix(intrinsics) -> np.ndarray:
    fx, fy, cx, cy = _unpack_intrinsics(intrinsics)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)


def _unpack_intrinsics(intrinsics) -> Tuple[float, float, float, float]:
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape == (3, 3):
        return float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    fx, fy, cx, cy = (float(x) for x in k.reshape(-1)[:4])
    return fx, fy, cx, cy


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def look_pose(position: Sequence[float], yaw: float = 0.0, pitch: float = 0.0,
              roll: float = 0.0) -> np.ndarray:
    """T_world_cam for a camera at `position`; yaw about world y (0 = looking along +z,
    +pi/2 = looking along +x), then pitch (positive = looking up, i.e. towards -y), roll."""
    T = np.eye(4)
    T[:3, :3] = rot_y(yaw) @ rot_x(pitch) @ rot_z(roll)
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def camera_pose(scene: Scene, t: float) -> np.ndarray:
    """Camera-to-world pose T_world_cam (4x4 float64) at time t [s]."""
    tr = scene.trajectory
    phi = tr.phase0 + tr.omega * t
    a, b = tr.radii
    x = tr.center[0] + a * math.sin(phi)
    z = tr.center[1] + b * math.cos(phi)
    dx = tr.omega * a * math.cos(phi)
    dz = -tr.omega * b * math.sin(phi)
    heading = math.atan2(dx, dz)
    # sway sideways (perpendicular to the walking direction)
    sway = tr.sway_amp * math.sin(2 * math.pi * tr.sway_freq * t + tr.sway_phase)
    x += sway * math.cos(heading)
    z -= sway * math.sin(heading)
    y = tr.height + tr.bob_amp * math.sin(2 * math.pi * tr.bob_freq * t + tr.bob_phase)
    yaw = heading + tr.yaw_amp * math.sin(2 * math.pi * tr.yaw_freq * t + tr.yaw_phase)
    pitch = tr.pitch_bias + tr.pitch_amp * math.sin(2 * math.pi * tr.pitch_freq * t
                                                    + tr.pitch_phase)
    roll = tr.roll_amp * math.sin(2 * math.pi * tr.roll_freq * t + tr.roll_phase)
    return look_pose((x, y, z), yaw, pitch, roll)


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (qx, qy, qz, qw), qw >= 0."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quat_to_rotmat(q: Sequence[float]) -> np.ndarray:
    """Unit quaternion (qx, qy, qz, qw) -> 3x3 rotation matrix."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


# ---------------------------------------------------------------------------------------
# ray casting
# ---------------------------------------------------------------------------------------
def _safe_inv(d: np.ndarray) -> np.ndarray:
    """1 / d per component, (N,3) -> (3,N) contiguous (components as rows)."""
    d = np.ascontiguousarray(np.asarray(d, dtype=np.float64).T)
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    return 1.0 / d


def _slab(origins, inv: np.ndarray, bmin: np.ndarray, bmax: np.ndarray,
          want_axis: bool = False):
    """Ray/box slab test, axis by axis on 1-D arrays (much faster than (N,3) reductions).

    origins: (3,) or (3,N); inv: (3,N) from _safe_inv.  Returns t_near, t_far and, with
    want_axis, the axis (N,) of the entry face."""
    tn = tf = ax = None
    for k in range(3):
        a = (bmin[k] - origins[k]) * inv[k]
        b = (bmax[k] - origins[k]) * inv[k]
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        if k == 0:
            tn, tf = lo, hi
            if want_axis:
                ax = np.zeros(lo.shape, dtype=np.int64)
        else:
            if want_axis:
                ax = np.where(lo > tn, k, ax)
            tn = np.maximum(tn, lo)
            tf = np.minimum(tf, hi)
    return tn, tf, ax


def _box_list(scene: Scene, time: float) -> List[Tuple[np.ndarray, np.ndarray, int]]:
    out = [(bx.bmin, bx.bmax, NUM_ROOM_SURFACES + i) for i, bx in enumerate(scene.boxes)]
    if scene.moving is not None:
        lo, hi = scene.moving.bounds(time)
        out.append((lo, hi, scene.moving_id))
    return out


def cast_rays(scene: Scene, origin: np.ndarray, dirs: np.ndarray, time: float = 0.0):
    """First hit of rays origin + t * dirs (dirs (N,3), need not be unit length).

    Returns t (N,), surface id (N,) int64, face axis (N,) int64 and normal (N,3) (inward
    on the room, outward on boxes).  The origin must lie inside the room.
    """
    origin = np.asarray(origin, dtype=np.float64)
    n = dirs.shape[0]
    inv = _safe_inv(dirs)
    # room, seen from inside: the exit distance along each axis
    t = axis = positive = None
    for k in range(3):
        pos_k = inv[k] > 0
        tk = np.where(pos_k, scene.room_max[k] - origin[k], scene.room_min[k] - origin[k]) * inv[k]
        if k == 0:
            t, axis, positive = tk, np.zeros(n, dtype=np.int64), pos_k
        else:
            closer = tk < t
            t = np.where(closer, tk, t)
            axis = np.where(closer, k, axis)
            positive = np.where(closer, pos_k, positive)
    sid = 2 * axis + positive.astype(np.int64)
    sign = np.where(positive, -1.0, 1.0)  # inward normal
    for bmin, bmax, bid in _box_list(scene, time):
        tn, tf, ax = _slab(origin, inv, bmin, bmax, want_axis=True)
        hit = (tn <= tf) & (tn > 1e-9) & (tn < t)
        if hit.any():
            t = np.where(hit, tn, t)
            sid = np.where(hit, bid, sid)
            axis = np.where(hit, ax, axis)
            d_ax = np.take_along_axis(inv, ax[None, :], axis=0)[0]
            sign = np.where(hit, np.where(d_ax > 0, -1.0, 1.0), sign)  # outward
    normal = np.zeros((n, 3))
    normal[np.arange(n), axis] = sign
    return t, sid, axis, normal


# ---------------------------------------------------------------------------------------
# textures
# ---------------------------------------------------------------------------------------
_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xC2B2AE3D27D4EB4F)
_M3 = np.uint64(0xFF51AFD7ED558CCD)
_M4 = np.uint64(0xC4CEB9FE1A85EC53)
_S33 = np.uint64(33)
_S11 = np.uint64(11)


def _hash2(m: Material, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Integer lattice (i, j) -> uniform [0, 1) (splitmix/murmur finaliser; uint64 wraps)."""
    h = (np.asarray(i).astype(np.uint64) * _M1) ^ (np.asarray(j).astype(np.uint64) * _M2)
    h ^= np.uint64(m.hash_seed)
    h ^= h >> _S33
    h *= _M3
    h ^= h >> _S33
    h *= _M4
    h ^= h >> _S33
    return (h >> _S11).astype(np.float64) * (1.0 / 9007199254740992.0)


def _value_noise(m: Material, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    xf = np.floor(x)
    yf = np.floor(y)
    fx = x - xf
    fy = y - yf
    xi = xf.astype(np.int64)
    yi = yf.astype(np.int64)
    sx = fx * fx * (3 - 2 * fx)
    sy = fy * fy * (3 - 2 * fy)
    v00 = _hash2(m, xi, yi)
    v10 = _hash2(m, xi + 1, yi)
    v01 = _hash2(m, xi, yi + 1)
    v11 = _hash2(m, xi + 1, yi + 1)
    top = v00 + (v10 - v00) * sx
    bot = v01 + (v11 - v01) * sx
    return top + (bot - top) * sy


def _fbm(m: Material, x: np.ndarray, y: np.ndarray, octaves: int) -> np.ndarray:
    total = np.zeros_like(x)
    amp, norm, freq = 1.0, 0.0, 1.0
    for o in range(octaves):
        # offset the octaves so their lattices do not line up
        total += amp * _value_noise(m, x * freq + 17.3 * o, y * freq - 9.1 * o)
        norm += amp
        amp *= 0.5
        freq *= 2.0
    return total / norm


def _albedo(m: Material, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Linear RGB albedo (N,3) of material m at texture coordinates (u, v) [m]."""
    s = m.scale
    if m.pattern == "checker":
        i = np.floor(u / s).astype(np.int64)
        j = np.floor(v / s).astype(np.int64)
        p = ((i + j) & 1).astype(np.float64)
        p = 0.15 + 0.7 * p + 0.3 * (_hash2(m, i, j) - 0.5)
    elif m.pattern == "stripes":
        ca, sa = math.cos(m.angle), math.sin(m.angle)
        w = ca * u + sa * v
        p = np.clip(0.5 + 1.2 * np.sin(2 * np.pi * w / s), 0.0, 1.0)
        p = 0.8 * p + 0.2 * (0.5 + 0.5 * np.sin(2 * np.pi * w / (0.23 * s)))
    elif m.pattern == "noise":
        p = _fbm(m, u / s, v / s, 5)
        p = np.clip((p - 0.5) * 2.2 + 0.5, 0.0, 1.0)
    elif m.pattern == "bricks":
        bw, bh, mortar = s, s / 3.0, 0.012
        row = np.floor(v / bh).astype(np.int64)
        uu = u + 0.5 * bw * (row & 1)
        col = np.floor(uu / bw).astype(np.int64)
        fu = uu - col * bw
        fv = v - row * bh
        is_mortar = (fu < mortar) | (fv < mortar)
        p = np.where(is_mortar, 1.0, 0.3 * _hash2(m, col, row))
    elif m.pattern == "tiles":
        grout = 0.015
        i = np.floor(u / s).astype(np.int64)
        j = np.floor(v / s).astype(np.int64)
        fu = u - i * s
        fv = v - j * s
        is_grout = (fu < grout) | (fv < grout)
        tile = 0.2 * ((i + j) & 1) + 0.35 * _hash2(m, i, j)
        p = np.where(is_grout, 1.0, tile)
    else:
        raise ValueError(f"unknown pattern {m.pattern!r}")
    col = m.color_a[None, :] * (1 - p[:, None]) + m.color_b[None, :] * p[:, None]
    # fine multiplicative detail (a few cm) so that every surface has image gradients
    fine = _fbm(m, u / 0.045 + 3.7, v / 0.045 - 1.3, 2)
    col = col * (1.0 - 0.5 * m.detail + m.detail * fine)[:, None]
    return col


def _uv(points: np.ndarray, axis: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Texture coordinates on an axis-aligned face: the two other world coordinates,
    (z, y) on x-faces, (x, z) on y-faces, (x, y) on z-faces."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    u = np.where(axis == 0, z, x)
    v = np.where(axis == 1, z, y)
    return u, v


def _shade(scene: Scene, origin: np.ndarray, dirs: np.ndarray, time: float):
    """Linear radiance (N,3) plus depth t (N,) and surface ids (N,)."""
    t, sid, axis, normal = cast_rays(scene, origin, dirs, time)
    points = origin[None, :] + t[:, None] * dirs
    tex_points = points
    if scene.moving is not None:
        on_moving = sid == scene.moving_id
        if on_moving.any():  # texture moves with the box
            tex_points = np.where(on_moving[:, None], points - scene.moving.center(time), points)
    u, v = _uv(tex_points, axis)
    albedo = np.empty((dirs.shape[0], 3))
    for s in np.unique(sid):
        sel = sid == s
        albedo[sel] = _albedo(scene.materials[int(s)], u[sel], v[sel])

    # Lambert from the point light, hard shadows cast by the static boxes
    to_light = scene.light_pos[None, :] - points
    dist = np.linalg.norm(to_light, axis=1)
    ldir = to_light / np.maximum(dist, 1e-9)[:, None]
    lam = np.clip((normal * ldir).sum(axis=1), 0.0, None)
    lit = lam > 0
    if lit.any() and scene.boxes:
        so = np.ascontiguousarray((points[lit] + 1e-6 * normal[lit]).T)
        sinv = _safe_inv(to_light[lit])
        blocked = np.zeros(so.shape[1], dtype=bool)
        for bx in scene.boxes:
            tn, tf, _ = _slab(so, sinv, bx.bmin, bx.bmax)
            blocked |= (tn <= tf) & (tf > 1e-6) & (tn < 1.0)
        shadow = np.ones_like(lam)
        shadow[np.flatnonzero(lit)[blocked]] = 0.0
        lam = lam * shadow
    atten = 1.0 / (1.0 + (dist / scene.light_falloff) ** 2)
    irradiance = scene.ambient + scene.light_intensity * lam * atten
    return albedo * irradiance[:, None], t, sid


def _camera_rays(width: int, height: int, intrinsics, du: float = 0.0, dv: float = 0.0):
    fx, fy, cx, cy = _unpack_intrinsics(intrinsics)
    u = np.arange(width, dtype=np.float64) + du
    v = np.arange(height, dtype=np.float64) + dv
    uu, vv = np.meshgrid(u, v)
    return np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], axis=-1).reshape(-1, 3)


def render_frame(scene: Scene, pose: np.ndarray, intrinsics, width: int, height: int,
                 time: float = 0.0, supersample: int = 2, gain: Optional[float] = None,
                 return_ids: bool = False):
    """Render one view.

    pose: T_world_cam (4x4); intrinsics: (fx, fy, cx, cy) or a 3x3 K; time: scene time [s]
    (moves the moving box, sets the global brightness); supersample: s x s rays per pixel
    for the colour (depth is always cast through the pixel centre); gain: overrides the
    scene's global brightness gain at `time`.

    Returns rgb uint8 [H,W,3] and depth float32 [H,W] (z in the camera frame, metres);
    with return_ids also the surface id map int64 [H,W] (scene.moving_id marks the
    moving box).
    """
    pose = np.asarray(pose, dtype=np.float64)
    R, origin = pose[:3, :3], pose[:3, 3]
    if np.any(origin <= scene.room_min) or np.any(origin >= scene.room_max):
        raise ValueError("camera is outside the room")
    g = scene.gain(time) if gain is None else float(gain)

    rays_c = _camera_rays(width, height, intrinsics)
    t, sid, _, _ = cast_rays(scene, origin, rays_c @ R.T, time)
    depth = t.reshape(height, width).astype(np.float32)  # ray z = 1 in the camera frame

    ss = max(1, int(supersample))
    radiance = np.zeros((height * width, 3))
    for k in range(ss * ss):
        du = ((k % ss) + 0.5) / ss - 0.5
        dv = ((k // ss) + 0.5) / ss - 0.5
        rc = _camera_rays(width, height, intrinsics, du, dv)
        rad, _, _ = _shade(scene, origin, rc @ R.T, time)
        radiance += rad
    radiance *= g / (ss * ss)
    srgb = np.clip(radiance, 0.0, 1.0) ** (1.0 / 2.2)
    rgb = np.round(srgb * 255.0).astype(np.uint8).reshape(height, width, 3)
    if return_ids:
        return rgb, depth, sid.reshape(height, width)
    return rgb, depth


# ---------------------------------------------------------------------------------------
# sequences on disk
# ---------------------------------------------------------------------------------------
def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """float metres -> uint16 TUM depth (depth * 5000, 0 = invalid / out of range)."""
    d = np.asarray(depth, dtype=np.float64) * DEPTH_SCALE
    ok = np.isfinite(d) & (d > 0) & (d <= 65535.0)
    return np.where(ok, np.round(np.where(ok, d, 0.0)), 0).astype(np.uint16)


def timestamps(num_frames: int, fps: float = FPS) -> np.ndarray:
    return np.arange(num_frames, dtype=np.float64) / fps


def generate_sequence(out_dir: str, num_frames: int, width: int, height: int, seed: int,
                      fov_deg: float = 70.0, moving_object: bool = False,
                      brightness_change: float = 0.0, supersample: int = 2, fps: float = FPS) -> dict:
    """Render a sequence into out_dir (TUM RGB-D layout, see the module docstring).

    Returns a dict with 'scene', 'intrinsics' (fx, fy, cx, cy), 'timestamps' (N,) and
    'poses' (N,4,4 camera-to-world)."""
    scene = make_scene(seed, moving_object=moving_object, brightness_change=brightness_change)
    intr = intrinsics_from_fov(width, height, fov_deg)
    os.makedirs(os.path.join(out_dir, "rgb"), exist_ok=True)
    os.makedirs(os.path.join(out_dir, "depth"), exist_ok=True)
    ts = timestamps(num_frames, fps)
    desc = (f"synthetic room, seed {seed}, {width}x{height}, fov {fov_deg:g} deg, "
            f"moving_object {bool(moving_object)}")
    rgb_lines = ["# color images", f"# {desc}", "# timestamp filename"]
    depth_lines = ["# depth maps (16-bit, depth [m] * 5000, 0 = invalid)", f"# {desc}",
                   "# timestamp filename"]
    gt_lines = ["# ground truth trajectory (camera-to-world T_world_cam, OpenCV camera axes)",
                f"# {desc}", "# timestamp tx ty tz qx qy qz qw"]
    poses = []
    for t in ts:
        pose = camera_pose(scene, float(t))
        poses.append(pose)
        rgb, depth = render_frame(scene, pose, intr, width, height, time=float(t),
                                  supersample=supersample)
        fname = f"{t:.6f}.png"
        pngio.write_rgb8(os.path.join(out_dir, "rgb", fname), rgb, filter_type="adaptive")
        pngio.write_gray16(os.path.join(out_dir, "depth", fname), depth_to_png16(depth),
                           filter_type="adaptive")
        rgb_lines.append(f"{t:.6f} rgb/{fname}")
        depth_lines.append(f"{t:.6f} depth/{fname}")
        q = rotmat_to_quat(pose[:3, :3])
        p = pose[:3, 3]
        gt_lines.append(f"{t:.6f} " + " ".join(f"{x:.9f}" for x in (*p, *q)))
    for fname, lines in (("rgb.txt", rgb_lines), ("depth.txt", depth_lines),
                         ("groundtruth.txt", gt_lines)):
        with open(os.path.join(out_dir, fname), "w") as f:
            f.write("\n".join(lines) + "\n")
    with open(os.path.join(out_dir, "intrinsics.txt"), "w") as f:
        f.write(" ".join(f"{x:.9g}" for x in intr) + f" {width} {height}\n")
    return {"scene": scene, "intrinsics": intr, "timestamps": ts, "poses": np.stack(poses)}


def _read_list(path: str) -> List[List[str]]:
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                rows.append(line.split())
    return rows


def read_groundtruth(path: str) -> Tuple[np.ndarray, np.ndarray]:
    """TUM groundtruth.txt -> timestamps (N,), poses (N,4,4) camera-to-world."""
    rows = _read_list(path)
    ts = np.array([float(r[0]) for r in rows])
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    for i, r in enumerate(rows):
        vals = [float(x) for x in r[1:8]]
        poses[i, :3, 3] = vals[:3]
        poses[i, :3, :3] = quat_to_rotmat(vals[3:])
    return ts, poses


def read_intrinsics(path: str) -> Tuple[Tuple[float, float, float, float], int, int]:
    with open(path) as f:
        vals = f.read().split()
    fx, fy, cx, cy = (float(x) for x in vals[:4])
    return (fx, fy, cx, cy), int(vals[4]), int(vals[5])


def load_sequence(seq_dir: str, load_images: bool = True) -> dict:
    """Read a folder written by generate_sequence.

    Returns 'timestamps' (N,), 'rgb_files', 'depth_files', 'poses' (N,4,4), 'intrinsics',
    'width', 'height' and, with load_images, 'rgb' (N,H,W,3) uint8 and 'depth' (N,H,W)
    float32 metres (0 = invalid)."""
    rgb_rows = _read_list(os.path.join(seq_dir, "rgb.txt"))
    depth_rows = _read_list(os.path.join(seq_dir, "depth.txt"))
    ts, poses = read_groundtruth(os.path.join(seq_dir, "groundtruth.txt"))
    intr, w, h = read_intrinsics(os.path.join(seq_dir, "intrinsics.txt"))
    out = {
        "timestamps": ts,
        "rgb_files": [os.path.join(seq_dir, r[1]) for r in rgb_rows],
        "depth_files": [os.path.join(seq_dir, r[1]) for r in depth_rows],
        "poses": poses, "intrinsics": intr, "width": w, "height": h,
    }
    if load_images:
        out["rgb"] = np.stack([read_image(p) for p in out["rgb_files"]])
        out["depth"] = np.stack([read_image(p).astype(np.float32) / DEPTH_SCALE
                                 for p in out["depth_files"]])
    return out
