"""tools/dvo_outputs.py (the aarch64 vs x86-64 comparison of scripts/ci_arm.sh, docs/DEPLOYMENT.md):
its metrics are test_quantize's, its budgets the documented ones, it reads what
tools/dvo_dump_outputs writes, and it fails a stream that leaves a budget."""
from __future__ import annotations

import importlib.util
import os
import struct
import subprocess

import numpy as np
import pytest

import test_quantize

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
SCRIPT = os.path.join(ROOT, "tools", "dvo_outputs.py")
_spec = importlib.util.spec_from_file_location("dvo_outputs", SCRIPT)
dvo_outputs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dvo_outputs)


def _stream(seed: int, n: int = 5, h: int = 8, w: int = 10):
    rng = np.random.default_rng(seed)
    frames = []
    for t in range(n):
        depth = rng.uniform(0.5, 10.0, (h, w)).astype(np.float32)
        if t == 0:
            r6 = np.zeros(6)
        else:
            r6 = np.concatenate([rng.normal(0, 0.02, 3), rng.normal(0, 0.05, 3)])
        pose = np.eye(4)
        pose[:3, :3] = test_quantize.rodrigues(r6[:3])
        pose[:3, 3] = r6[3:]
        pose = pose.astype(np.float32).astype(np.float64)
        frames.append(dvo_outputs.Frame(depth, pose, r6.astype(np.float32).astype(np.float64), t, t == 0))
    return frames


def _perturb(frames, depth_rel=0.0, pose_rel=0.0, seed=9):
    rng = np.random.default_rng(seed)
    out = []
    for f in frames:
        depth = (f.depth * (1 + depth_rel * rng.choice([-1, 1], f.depth.shape))).astype(np.float32)
        pose6 = f.pose6 * (1 + pose_rel) if not f.is_first_frame else f.pose6
        pose = np.eye(4)
        pose[:3, :3] = test_quantize.rodrigues(pose6[:3])
        pose[:3, 3] = pose6[3:]
        out.append(dvo_outputs.Frame(depth, pose, pose6, f.frame_index, f.is_first_frame))
    return out


def test_metrics_are_test_quantize_ones():
    a, b = _stream(1), _perturb(_stream(1), 3e-3, 2e-3)
    ours, theirs = dvo_outputs.differences(b, a), test_quantize.differences(b, a)
    assert set(theirs) <= set(ours)
    for k in theirs:
        np.testing.assert_array_equal(ours[k], theirs[k], err_msg=k)


def test_angle_metrics_on_hand_made_cases():
    # test_quantize.py takes these two from dvo_outputs.py, so check them against known angles.
    for angle in (1e-6, 1e-3, 0.1, 1.0, 3.0):
        axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
        R = test_quantize.rodrigues(axis * angle)
        assert dvo_outputs.rotation_angle_deg(R) == pytest.approx(np.degrees(angle), rel=1e-9, abs=1e-12)
    assert dvo_outputs.vector_angle_deg(np.array([1.0, 0, 0]), np.array([0, 2.0, 0])) == pytest.approx(90.0)
    assert dvo_outputs.vector_angle_deg(np.array([1.0, 1, 0]), np.array([3.0, 0, 0])) == pytest.approx(45.0)
    assert dvo_outputs.vector_angle_deg(np.array([1.0, 0, 0]), np.array([-1.0, 1e-9, 0])) == pytest.approx(180.0)


def test_budgets_are_the_documented_ones():
    b = dict((p, dict(v)) for p, v in dvo_outputs.BUDGETS.items())
    assert b["int8"] == {"absrel": test_quantize.INT8_DEPTH_ABSREL, "rotation_deg": test_quantize.INT8_ROTATION_DEG,
                         "translation_dir_deg": test_quantize.INT8_TRANSLATION_DIR_DEG}
    assert b["fp16"] == {"absrel": test_quantize.FP16_DEPTH_ABSREL, "pose6_rel_l2": test_quantize.FP16_POSE6_REL_L2}
    assert b["fp32"] == {"depth_rel_l2": 1e-4, "pose6_rel_l2": 1e-4, "pose_rel_l2": 1e-4}


def _outputs(frames):
    return dvo_outputs.Outputs("x", "k", "m", "a", 1, frames)


@pytest.mark.parametrize("precision,depth_rel,pose_rel,fails", [
    ("fp32", 0.0, 0.0, False), ("fp32", 5e-5, 5e-5, False), ("fp32", 3e-4, 0.0, True), ("fp32", 0.0, 3e-4, True),
    ("fp16", 5e-4, 5e-4, False), ("fp16", 2e-3, 0.0, True), ("fp16", 0.0, 2e-3, True),
    ("int8", 5e-3, 1e-3, False), ("int8", 0.02, 0.0, True), ("int8", 0.0, 0.5, True),
])
def test_compare_fails_outside_the_budget(capsys, precision, depth_rel, pose_rel, fails):
    ref = _stream(2)
    problems = dvo_outputs.compare(_outputs(ref), _outputs(_perturb(ref, depth_rel, pose_rel)), precision, "t")
    assert bool(problems) == fails, problems
    assert ("FAIL" in capsys.readouterr().out) == fails


def _write(path, frames, kernels=b"x86_vnni"):
    h, w = frames[0].depth.shape
    with open(path, "wb") as f:
        f.write(dvo_outputs.OUT_MAGIC + struct.pack("<4I", len(frames), w, h, 2))
        f.write(kernels.ljust(16, b"\0") + b"crocodvo-small".ljust(64, b"\0") + b"x86_64".ljust(16, b"\0") + bytes(8))
        for fr in frames:
            f.write(fr.pose.astype("<f4").tobytes() + fr.pose6.astype("<f4").tobytes())
            f.write(struct.pack("<2I", fr.frame_index, int(fr.is_first_frame)) + fr.depth.astype("<f4").tobytes())


def test_file_round_trip_and_cli_exit_codes(tmp_path):
    ref = _stream(3)
    _write(tmp_path / "a.bin", ref)
    _write(tmp_path / "b.bin", _perturb(ref, 0.02, 0.0))
    back = dvo_outputs.read_outputs(str(tmp_path / "a.bin"))
    assert (back.kernels, back.model, back.arch, back.threads) == ("x86_vnni", "crocodvo-small", "x86_64", 2)
    for x, y in zip(back.frames, ref):
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.pose6, y.pose6)
    run = lambda *a: subprocess.run(["/usr/bin/python3", SCRIPT, "compare", *a], capture_output=True, text=True)
    assert run("--precision", "int8", str(tmp_path / "a.bin"), str(tmp_path / "a.bin")).returncode == 0
    r = run("--precision", "int8", str(tmp_path / "a.bin"), str(tmp_path / "b.bin"))
    assert r.returncode == 1 and "absrel over 0.01" in r.stdout, r.stdout
    (tmp_path / "c.bin").write_bytes((tmp_path / "a.bin").read_bytes()[:-4])
    assert run("--precision", "fp32", str(tmp_path / "a.bin"), str(tmp_path / "c.bin")).returncode == 2


def test_frames_file(tmp_path):
    names = dvo_outputs.write_frames(os.path.join(ROOT, "data", "sample_stream"), str(tmp_path / "f.bin"), 3)
    data = (tmp_path / "f.bin").read_bytes()
    w, h, n, fmt = struct.unpack_from("<4I", data, 8)
    assert data[:8] == dvo_outputs.FRAMES_MAGIC and (n, fmt) == (3, 0) and len(data) == 24 + n * h * w * 3
    first = dvo_outputs._read_png(os.path.join(ROOT, "data", "sample_stream", names[0]))[:, :, :3]
    assert np.array_equal(np.frombuffer(data, np.uint8, h * w * 3, 24).reshape(h, w, 3), first)
