"""Tests for the synthetic RGB-D stream generator and the PNG reader/writer."""
from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "models"))

from crocodvo import pngio, synthetic  # noqa: E402

W, H, N = 128, 96, 6  # nearest-pixel depth lookups need some resolution


# ---------------------------------------------------------------------------------------
# helpers written independently of the module under test
# ---------------------------------------------------------------------------------------
def quat_to_R(qx, qy, qz, qw):
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
    ])


def parse_listing(path):
    header, rows = [], []
    with open(path) as f:
        for line in f:
            line = line.rstrip("\n")
            if line.startswith("#"):
                header.append(line)
            elif line.strip():
                rows.append(line.split())
    return header, rows


def load_gt(seq):
    _, rows = parse_listing(os.path.join(seq, "groundtruth.txt"))
    ts, poses, quats = [], [], []
    for r in rows:
        assert len(r) == 8
        v = [float(x) for x in r]
        ts.append(v[0])
        q = np.array(v[4:8])
        quats.append(q)
        T = np.eye(4)
        T[:3, :3] = quat_to_R(*q)
        T[:3, 3] = v[1:4]
        poses.append(T)
    return np.array(ts), np.stack(poses), np.stack(quats)


def load_intrinsics(seq):
    with open(os.path.join(seq, "intrinsics.txt")) as f:
        lines = [ln for ln in f.read().splitlines() if ln.strip()]
    assert len(lines) == 1
    v = lines[0].split()
    assert len(v) == 6
    return [float(x) for x in v[:4]], int(v[4]), int(v[5])


def load_frames(seq):
    _, rgb_rows = parse_listing(os.path.join(seq, "rgb.txt"))
    _, dep_rows = parse_listing(os.path.join(seq, "depth.txt"))
    rgb = np.stack([pngio.read_png(os.path.join(seq, r[1])) for r in rgb_rows])
    dep = np.stack([pngio.read_png(os.path.join(seq, r[1])) for r in dep_rows])
    return rgb, dep.astype(np.float64) / 5000.0


def reprojection_check(depth0, depth1, T0, T1, K, mask0=None):
    """Lift frame-0 pixels with depth0, move them into frame 1 with camera-to-world poses
    T0, T1 and compare the projected z with depth1 at the nearest pixel.  Returns the
    fraction of usable pixels with relative error < 2 % and the number of usable pixels."""
    fx, fy, cx, cy = K
    h, w = depth0.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    valid = depth0 > 0
    if mask0 is not None:
        valid &= mask0
    z = depth0[valid]
    X0 = np.stack([(u[valid] - cx) / fx * z, (v[valid] - cy) / fy * z, z])
    Xw = T0[:3, :3] @ X0 + T0[:3, 3:4]
    X1 = T1[:3, :3].T @ (Xw - T1[:3, 3:4])
    z1 = X1[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u1 = np.round(fx * X1[0] / z1 + cx)
        v1 = np.round(fy * X1[1] / z1 + cy)
    inside = (z1 > 0.05) & (u1 >= 0) & (u1 < w) & (v1 >= 0) & (v1 < h)
    d1 = np.zeros_like(z1)
    d1[inside] = depth1[v1[inside].astype(int), u1[inside].astype(int)]
    usable = inside & (d1 > 0)
    rel = np.abs(d1[usable] - z1[usable]) / d1[usable]
    return float(np.mean(rel < 0.02)), int(usable.sum())


# ---------------------------------------------------------------------------------------
# fixtures
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def static_seq(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("static"))
    info = synthetic.generate_sequence(out, N, W, H, seed=11)
    return out, info


@pytest.fixture(scope="module")
def dynamic_seq(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("dynamic"))
    info = synthetic.generate_sequence(out, N, W, H, seed=5, moving_object=True)
    return out, info


# ---------------------------------------------------------------------------------------
# PNG
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("filter_type", [0, 1, 2, 3, 4, "adaptive"])
def test_png_roundtrip(tmp_path, filter_type):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(13, 17, 3), dtype=np.uint8)
    rgb[:4] = 200  # flat area, so the filters really differ from the raw bytes
    gray = rng.integers(0, 65536, size=(11, 9), dtype=np.uint16)
    gray[0, 0] = 0x1234
    p1, p2 = tmp_path / "a.png", tmp_path / "b.png"
    pngio.write_rgb8(p1, rgb, filter_type=filter_type)
    pngio.write_gray16(p2, gray, filter_type=filter_type)
    a, b = pngio.read_png(p1), pngio.read_png(p2)
    assert a.dtype == np.uint8 and a.shape == rgb.shape and np.array_equal(a, rgb)
    assert b.dtype == np.uint16 and b.shape == gray.shape and np.array_equal(b, gray)
    data = p2.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    # IHDR: width, height, bit depth 16, colour type 0 (grey)
    assert struct.unpack(">IIBB", data[16:26]) == (9, 11, 16, 0)
    assert struct.unpack(">IIBB", p1.read_bytes()[16:26]) == (17, 13, 8, 2)
    if filter_type == 0:  # 16-bit samples are big-endian after the filter byte
        idat_len = struct.unpack(">I", data[33:37])[0]
        raw = zlib.decompress(data[41:41 + idat_len])
        assert raw[:3] == b"\x00\x12\x34"


def _paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    if pa <= pb and pa <= pc:
        return a
    return b if pb <= pc else c


def _handmade_png(img, bit_depth, color_type, row_filters):
    """Build a PNG byte by byte, with plain Python filtering (independent of pngio)."""
    h, w = img.shape[:2]
    chans = 1 if img.ndim == 2 else img.shape[2]
    bpp = chans * bit_depth // 8
    rows = []
    for y in range(h):
        if bit_depth == 16:
            rows.append(bytes(img[y].astype(">u2").tobytes()))
        else:
            rows.append(bytes(img[y].astype(np.uint8).tobytes()))
    out = bytearray()
    prev = bytes(len(rows[0]))
    for y, raw in enumerate(rows):
        ft = row_filters[y % len(row_filters)]
        line = bytearray([ft])
        for i, x in enumerate(raw):
            a = raw[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            pred = [0, a, b, (a + b) // 2, _paeth(a, b, c)][ft]
            line.append((x - pred) % 256)
        out += line
        prev = raw

    return _png_from_scanlines(w, h, bit_depth, color_type, bytes(out))


def _png_from_scanlines(w, h, bit_depth, color_type, scanlines):
    def chunk(tag, body):
        return struct.pack(">I", len(body)) + tag + body + struct.pack(
            ">I", zlib.crc32(tag + body) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, color_type, 0, 0, 0)
    comp = zlib.compress(scanlines)
    # split the data over two IDAT chunks, which readers must concatenate
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"tEXt", b"Comment\x00hi")
            + chunk(b"IDAT", comp[:10]) + chunk(b"IDAT", comp[10:]) + chunk(b"IEND", b""))


def test_png_reader_all_filter_types(tmp_path):
    rng = np.random.default_rng(1)
    # smooth + noisy content so that each predictor gives different residuals
    yy, xx = np.mgrid[0:10, 0:12]
    rgb = np.stack([xx * 20, yy * 25, (xx + yy) * 10], axis=-1) % 256
    rgb = (rgb + rng.integers(0, 40, size=rgb.shape)).astype(np.uint8)
    filters = [0, 1, 2, 3, 4, 4, 3, 2, 1, 0]
    data = _handmade_png(rgb, 8, 2, filters)
    (tmp_path / "rgb.png").write_bytes(data)
    got = pngio.read_png(tmp_path / "rgb.png")
    assert got.dtype == np.uint8 and np.array_equal(got, rgb)

    gray = (yy * 3000 + xx * 700 + rng.integers(0, 300, size=yy.shape)).astype(np.uint16)
    got16 = pngio.decode_png(_handmade_png(gray, 16, 0, [4, 3, 1, 2, 0]))
    assert got16.dtype == np.uint16 and np.array_equal(got16, gray)

    rgba = rng.integers(0, 256, size=(5, 7, 4), dtype=np.uint8)
    assert np.array_equal(pngio.decode_png(_handmade_png(rgba, 8, 6, [1, 3, 4, 2, 3])), rgba)

    # corruption is detected, and an unknown filter type is rejected
    bad = bytearray(data)
    bad[-20] ^= 0xFF
    with pytest.raises(ValueError):
        pngio.decode_png(bytes(bad))
    with pytest.raises(ValueError):
        pngio.decode_png(_png_from_scanlines(2, 1, 8, 2, bytes([5]) + bytes(6)))
    assert pngio.decode_png(_png_from_scanlines(2, 1, 8, 2, bytes([0, 1, 2, 3, 4, 5, 6]))
                            ).tolist() == [[[1, 2, 3], [4, 5, 6]]]


# ---------------------------------------------------------------------------------------
# generator
# ---------------------------------------------------------------------------------------
def _all_files(root):
    out = {}
    for d, _, files in os.walk(root):
        for f in files:
            p = os.path.join(d, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = fh.read()
    return out


def test_determinism(tmp_path):
    a, b, c = (str(tmp_path / n) for n in ("a", "b", "c"))
    synthetic.generate_sequence(a, 3, 40, 32, seed=3, moving_object=True)
    synthetic.generate_sequence(b, 3, 40, 32, seed=3, moving_object=True)
    synthetic.generate_sequence(c, 3, 40, 32, seed=4, moving_object=True)
    fa, fb, fc = _all_files(a), _all_files(b), _all_files(c)
    assert len(fa) == 3 * 2 + 4
    assert fa == fb  # identical bytes, every file
    assert fa.keys() == fc.keys()
    for name in fa:
        if name.startswith("rgb/"):
            ia = pngio.read_png(os.path.join(a, name)).astype(int)
            ic = pngio.read_png(os.path.join(c, name)).astype(int)
            assert np.abs(ia - ic).mean() > 5, name
    assert fa["groundtruth.txt"] != fc["groundtruth.txt"]


def _empty_room(seed=0):
    scene = synthetic.make_scene(seed)
    scene.boxes = []
    scene.materials = scene.materials[:synthetic.NUM_ROOM_SURFACES]
    scene.moving = None
    return scene


def test_depth_matches_geometry():
    scene = _empty_room()
    w, h = 80, 60
    K = synthetic.intrinsics_from_fov(w, h, 60.0)
    # looking along +z at the far wall from 2.3 m away
    z0 = scene.room_max[2] - 2.3
    rgb, depth, ids = synthetic.render_frame(scene, synthetic.look_pose((0.1, 0.0, z0)), K,
                                             w, h, return_ids=True)
    wall = ids == synthetic.ROOM_Z_MAX
    assert wall.mean() > 0.6
    assert np.abs(depth[wall] - 2.3).max() < 1e-4  # z distance, not ray length
    assert depth.dtype == np.float32 and np.all(depth > 0)
    # looking along +x (yaw +90 deg) at the x+ wall from 1.7 m away
    x0 = scene.room_max[0] - 1.7
    _, depth, ids = synthetic.render_frame(
        scene, synthetic.look_pose((x0, 0.05, 0.3), yaw=math.pi / 2), K, w, h, return_ids=True)
    wall = ids == synthetic.ROOM_X_MAX
    assert wall.mean() > 0.5
    assert np.abs(depth[wall] - 1.7).max() < 1e-4
    # a box face 1.25 m ahead, looking along -z (yaw 180 deg)
    scene.boxes = [synthetic.Box(np.array([-0.4, -0.3, -2.0]), np.array([0.4, 0.3, -1.25]))]
    scene.materials.append(scene.materials[0])
    _, depth, ids = synthetic.render_frame(
        scene, synthetic.look_pose((0.0, 0.0, 0.0), yaw=math.pi), K, w, h, return_ids=True)
    face = ids == synthetic.NUM_ROOM_SURFACES
    assert face[h // 2, w // 2] and 0.05 < face.mean() < 0.9
    assert np.abs(depth[face] - 1.25).max() < 1e-4
    assert np.all(depth[~face] > 1.25)
    # TUM encoding of the depth map
    enc = synthetic.depth_to_png16(depth)
    assert enc.dtype == np.uint16 and np.all(enc[face] == 6250)
    assert synthetic.depth_to_png16(np.array([[0.0, np.inf, 20.0, 1.0]])).tolist() == \
        [[0, 0, 0, 5000]]


def test_files_and_poses(static_seq):
    seq, info = static_seq
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt"):
        header, rows = parse_listing(os.path.join(seq, name))
        assert header and all(h.startswith("#") for h in header)
        assert len(rows) == N
    _, rgb_rows = parse_listing(os.path.join(seq, "rgb.txt"))
    _, dep_rows = parse_listing(os.path.join(seq, "depth.txt"))
    for i, (r, d) in enumerate(zip(rgb_rows, dep_rows)):
        assert r == [f"{i / 30:.6f}", f"rgb/{i / 30:.6f}.png"]
        assert d == [f"{i / 30:.6f}", f"depth/{i / 30:.6f}.png"]
        assert os.path.isfile(os.path.join(seq, r[1])) and os.path.isfile(os.path.join(seq, d[1]))
    ts, poses, quats = load_gt(seq)
    assert np.allclose(ts, np.arange(N) / 30.0, atol=1e-6)
    assert np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-6)
    assert np.all(quats[:, 3] >= 0)
    # the file's poses are the generator's camera-to-world poses
    assert np.allclose(poses, info["poses"], atol=1e-6)
    for T in poses:
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
    # the camera moves, smoothly (< 10 cm and < 10 deg per frame)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert np.all(steps > 1e-3) and np.all(steps < 0.1)
    for a, b in zip(poses[:-1], poses[1:]):
        ang = math.acos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1))
        assert ang < math.radians(10)
    K, w, h = load_intrinsics(seq)
    assert (w, h) == (W, H)
    fx = 0.5 * W / math.tan(math.radians(70) / 2)
    assert np.allclose(K, [fx, fx, (W - 1) / 2, (H - 1) / 2], atol=1e-5)
    # the module's own reader agrees
    loaded = synthetic.load_sequence(seq)
    assert np.allclose(loaded["poses"], poses) and loaded["rgb"].shape == (N, H, W, 3)


def test_images_textured_and_frames_overlap(static_seq):
    seq, _ = static_seq
    rgb, depth = load_frames(seq)
    assert rgb.shape == (N, H, W, 3) and rgb.dtype == np.uint8
    grey = rgb.astype(np.float64).mean(axis=-1)
    for g in grey:
        assert g.std() > 10.0
        assert 30 < g.mean() < 230
        # local gradients exist almost everywhere (texture, not flat shading)
        gx = np.abs(np.diff(g, axis=1))
        assert np.mean(gx > 1.0) > 0.3
    for a, b in zip(grey[:-1], grey[1:]):
        mad = np.abs(a - b).mean()
        assert 1.0 < mad < 60.0
    assert np.all(depth > 0) and np.all(depth < 13.0)  # closed room: every pixel valid


def test_reprojection_static(static_seq):
    seq, _ = static_seq
    _, depth = load_frames(seq)
    _, poses, _ = load_gt(seq)
    K, _, _ = load_intrinsics(seq)
    for j in (1, 3, N - 1):
        frac, n = reprojection_check(depth[0], depth[j], poses[0], poses[j], K)
        assert n > 0.5 * W * H
        assert frac > 0.9, (j, frac)
    # negative control: reading the poses as world-to-camera must break the consistency
    inv = [np.linalg.inv(T) for T in poses]
    frac_bad, _ = reprojection_check(depth[0], depth[N - 1], inv[0], inv[N - 1], K)
    assert frac_bad < 0.8, frac_bad


def test_reprojection_dynamic(dynamic_seq):
    seq, info = dynamic_seq
    scene = info["scene"]
    _, depth = load_frames(seq)
    _, poses, _ = load_gt(seq)
    K, _, _ = load_intrinsics(seq)
    ts = info["timestamps"]
    _, d0, ids0 = synthetic.render_frame(scene, poses[0], K, W, H, time=ts[0], return_ids=True)
    assert np.allclose(d0, depth[0], atol=1e-3)
    moving = ids0 == scene.moving_id
    assert moving.sum() > 20  # the moving box is in view
    j = N - 1
    frac, _ = reprojection_check(depth[0], depth[j], poses[0], poses[j], K, mask0=~moving)
    assert frac > 0.9, frac
    # the object really moves: its pixels do not follow the camera motion
    frac_mov, _ = reprojection_check(depth[0], depth[j], poses[0], poses[j], K, mask0=moving)
    assert frac_mov < 0.5, frac_mov
    c0, c1 = scene.moving.center(ts[0]), scene.moving.center(ts[j])
    assert np.linalg.norm(c1 - c0) > 0.05


def test_brightness_change(tmp_path):
    scene = synthetic.make_scene(2, brightness_change=0.2)
    K = synthetic.intrinsics_from_fov(W, H)
    pose = synthetic.camera_pose(scene, 0.0)
    a, da = synthetic.render_frame(scene, pose, K, W, H, gain=1.0)
    b, db = synthetic.render_frame(scene, pose, K, W, H, gain=0.8)
    assert np.array_equal(da, db)
    ratio = b.astype(float).mean() / a.astype(float).mean()
    assert 0.8 < ratio < 0.97
    gains = [scene.gain(t) for t in np.linspace(0, 3, 50)]
    assert max(gains) - min(gains) > 0.2
    assert synthetic.make_scene(2).gain(1.234) == 1.0


def test_cli(tmp_path):
    out = tmp_path / "cli"
    r = subprocess.run([sys.executable, os.path.join(REPO, "scripts", "make_sample_stream.py"),
                        "--out", str(out), "--frames", "2", "--width", "24", "--height", "16",
                        "--seed", "9"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(out / "rgb")) == ["0.000000.png", "0.033333.png"]
    assert pngio.read_png(out / "depth" / "0.033333.png").shape == (16, 24)
    assert load_intrinsics(str(out))[1:] == (24, 16)


def test_sample_stream_matches_generator():
    seq = os.path.join(REPO, "data", "sample_stream")
    assert os.path.isfile(os.path.join(seq, "rgb.txt")), "data/sample_stream is shipped with the repository"
    K, w, h = load_intrinsics(seq)
    assert (w, h) == (160, 128)
    _, rows = parse_listing(os.path.join(seq, "rgb.txt"))
    assert len(rows) == 24
    scene = synthetic.make_scene(7)
    ts, poses, _ = load_gt(seq)
    assert np.allclose(poses[0], synthetic.camera_pose(scene, 0.0), atol=1e-6)
    rgb, depth = synthetic.render_frame(scene, poses[0], K, w, h, time=0.0)
    disk = pngio.read_png(os.path.join(seq, rows[0][1]))
    # tolerate last-bit float differences between machines, not a different scene
    assert np.mean(disk == rgb) > 0.99 and np.abs(disk.astype(int) - rgb).max() <= 2
    _, drows = parse_listing(os.path.join(seq, "depth.txt"))
    d_disk = pngio.read_png(os.path.join(seq, drows[0][1])).astype(np.float64) / 5000.0
    assert np.abs(d_disk - depth).max() < 2e-4


def test_frame_rate_samples_the_same_camera_path(tmp_path):
    # A higher --fps renders the same path in time with less motion per frame.
    a = synthetic.generate_sequence(str(tmp_path / "30"), 3, 32, 24, seed=5, supersample=1)
    b = synthetic.generate_sequence(str(tmp_path / "90"), 7, 32, 24, seed=5, supersample=1, fps=90.0)
    assert np.allclose(np.diff(b["timestamps"]), 1.0 / 90.0)
    assert np.allclose(b["poses"][::3], a["poses"], atol=1e-12)  # 90 Hz frames 0, 3, 6 = 30 Hz 0, 1, 2
    step30 = np.linalg.norm(a["poses"][1][:3, 3] - a["poses"][0][:3, 3])
    step90 = np.linalg.norm(b["poses"][1][:3, 3] - b["poses"][0][:3, 3])
    assert 0 < step90 < 0.5 * step30
