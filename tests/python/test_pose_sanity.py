"""Pose sanity: properties of the runtime's pose with its default options (pose_symmetric on),
on generated frames (data/sample_stream) and real ones (visp-images-data, which scripts/setup.sh
installs: mbt/cube, a still camera while a hand moves a cube; cube/, the camera moving):

* the same frame pushed twice gives the identity: rotation <= 0.01 deg, translation <= 1e-4 of
  the median depth, with and without pose_refine;
* the pair (b, a) gives the inverse rotation of (a, b) within 0.05 deg, with and without
  pose_refine;
* a still camera, with pose_refine: the chained trajectory stays within 0.5 deg and 2 % of the
  median depth over the whole sequence (real: mbt/cube's 218 frames; generated: one sample frame
  with fresh sensor noise on every frame), and pose_confidence says the frames agree;
* the paper's head (pose_symmetric = 0) on the same frame twice is exactly what the default
  removes: its pose differs from the symmetric one and from the identity.
"""
import glob
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import dvo_ctypes
from test_quantize import TRAINED_DVO, sample_frames

VISP = os.environ.get("DVO_VISP_IMAGES", "/usr/share/visp-images-data/ViSP-images")
SAMPLE_K = (114.251841, 114.251841, 79.5, 63.5)  # data/sample_stream/intrinsics.txt, at 160x128
MODEL_SIZE = (160, 128)


def rotation_deg(T) -> float:
    """The rotation's angle, from sin and cos both: arccos alone turns the float32 rounding of an
    identity (1 - 6e-8) into 0.02 deg."""
    R = np.asarray(T, np.float64)[:3, :3]
    sin = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    cos = 0.5 * (np.trace(R) - 1.0)
    return float(np.degrees(np.arctan2(sin, cos)))


def open_session(lib, model, K=None, symmetric=True):
    return dvo_ctypes.Session(model, 2, K, pose_symmetric=symmetric)


@pytest.fixture(scope="module")
def lib():
    from conftest import require_file
    require_file(dvo_ctypes.LIBRARY, "libdvo.so")
    require_file(TRAINED_DVO, "the trained .dvo")
    return dvo_ctypes.load()


@pytest.fixture(scope="module")
def model(lib):
    with dvo_ctypes.Model(lib, TRAINED_DVO, None) as m:
        info = m.info
        assert (info.width, info.height) == MODEL_SIZE
        yield m


def visp_still_frames():
    """mbt/cube's frames at the model's size and its calibration scaled to it."""
    from PIL import Image
    from conftest import require_file
    folder = os.path.join(VISP, "mbt", "cube")
    require_file(folder, "visp-images-data's mbt/cube (scripts/setup.sh installs the package)")
    files = sorted(glob.glob(os.path.join(folder, "image*.pgm")))
    assert len(files) == 218, len(files)
    cam = ET.parse(os.path.join(VISP, "mbt", "cube.xml")).getroot().find("camera")
    px, py, u0, v0 = (float(cam.find(k).text) for k in ("px", "py", "u0", "v0"))
    frames = []
    for f in files:
        img = Image.open(f).convert("L")
        w, h = img.size
        grey = np.asarray(img.resize(MODEL_SIZE, Image.BILINEAR))
        frames.append(np.ascontiguousarray(np.repeat(grey[:, :, None], 3, 2)))
    sx, sy = MODEL_SIZE[0] / w, MODEL_SIZE[1] / h
    K = (px * sx, py * sy, (u0 + 0.5) * sx - 0.5, (v0 + 0.5) * sy - 0.5)
    return frames, K


def visp_moving_pair():
    """Two consecutive frames of cube/ while the camera moves (frames 30 and 31), and the
    intrinsics ViSP's example uses for that grabber, at the model's size."""
    from PIL import Image
    from conftest import require_file
    frames = []
    for i in (30, 31):
        path = os.path.join(VISP, "cube", "image.%04d.pgm" % i)
        require_file(path, "visp-images-data's cube/ (scripts/setup.sh installs the package)")
        grey = np.asarray(Image.open(path).convert("L").resize(MODEL_SIZE, Image.BILINEAR))
        frames.append(np.ascontiguousarray(np.repeat(grey[:, :, None], 3, 2)))
    sx, sy = MODEL_SIZE[0] / 384, MODEL_SIZE[1] / 288
    return frames, (600 * sx, 600 * sy, 192.5 * sx - 0.5, 144.5 * sy - 0.5)


def frame_pairs():
    """(name, frame a, frame b, intrinsics): generated and real pairs with motion between them."""
    s = sample_frames()
    (ca, cb), K = visp_moving_pair()
    return [("generated", s[5], s[6], SAMPLE_K), ("generated, 3 steps", s[10], s[13], SAMPLE_K),
            ("real (cube/)", ca, cb, K)]


def push_pair(session, a, b):
    session.reset()
    session.push(a)
    return session.push(b)


@pytest.mark.parametrize("refine", [False, True], ids=["head", "pose_refine"])
def test_the_same_frame_twice_is_the_identity(lib, model, refine):
    for name, a, _, K in frame_pairs():
        with open_session(lib, model, K if refine else None) as s:
            r = push_pair(s, a, a)
        median_depth = float(np.median(r.depth))
        assert median_depth > 0
        assert rotation_deg(r.pose) <= 0.01, (name, rotation_deg(r.pose))
        assert np.linalg.norm(r.pose[:3, 3]) <= 1e-4 * median_depth, (name, r.pose[:3, 3], median_depth)
        if refine:  # the frame explains itself
            assert r.pose_confidence > 0.99, (name, r.pose_confidence)


@pytest.mark.parametrize("refine", [False, True], ids=["head", "pose_refine"])
def test_the_reversed_pair_gives_the_inverse_rotation(lib, model, refine):
    for name, a, b, K in frame_pairs():
        with open_session(lib, model, K if refine else None) as s:
            ab = push_pair(s, a, b).pose
            ba = push_pair(s, b, a).pose
        assert rotation_deg(ab) > 0.05, (name, "no motion to invert", rotation_deg(ab))
        assert rotation_deg(ab @ ba) <= 0.05, (name, rotation_deg(ab), rotation_deg(ab @ ba))


def still_trajectory(session, frames):
    """(accumulated rotation in degrees, accumulated translation / the median depth, the lowest
    pose confidence) of the chained poses."""
    T = np.eye(4)
    depths, confidences = [], []
    for i, f in enumerate(frames):
        r = session.push(f)
        T = T @ r.pose
        depths.append(float(np.median(r.depth)))
        if i > 0:
            confidences.append(r.pose_confidence)
    return rotation_deg(T), float(np.linalg.norm(T[:3, 3]) / np.median(depths)), min(confidences)


def test_a_still_real_camera_stays_still(lib, model):
    frames, K = visp_still_frames()
    with open_session(lib, model, K) as s:
        rot, trans, confidence = still_trajectory(s, frames)
    assert rot <= 0.5 and trans <= 0.02, (rot, trans)
    assert confidence > 0.9, confidence


def test_a_still_generated_camera_with_sensor_noise_stays_still(lib, model):
    rng = np.random.default_rng(7)
    base = sample_frames()[8].astype(np.float64)
    # Sensor noise of 2 grey levels (sigma), fresh on every frame, as a real camera's.
    frames = [np.clip(np.rint(base + rng.normal(0, 2.0, base.shape)), 0, 255).astype(np.uint8) for _ in range(40)]
    with open_session(lib, model, SAMPLE_K) as s:
        rot, trans, confidence = still_trajectory(s, frames)
    assert rot <= 0.5 and trans <= 0.02, (rot, trans)
    assert confidence > 0.9, confidence


def test_the_paper_head_is_not_antisymmetric(lib, model):
    """What pose_symmetric changes: the paper's head reads (a, a) as a motion."""
    a = sample_frames()[5]
    with open_session(lib, model, symmetric=False) as paper, open_session(lib, model) as symmetric:
        p = push_pair(paper, a, a)
        q = push_pair(symmetric, a, a)
    assert not np.allclose(p.pose6, 0.0) and np.array_equal(q.pose6, np.zeros(6)), (p.pose6, q.pose6)
