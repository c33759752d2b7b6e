"""The dvo Python package (python/dvo, docs/API.md "Python") against the C API and the golden files.

* every golden model through dvo.Session (the paper's head, as the goldens hold) gives the committed
  PyTorch outputs within the parity budget, and bit for bit what the C API gives through the tests'
  own ctypes calls (dvo_ctypes);
* a model opened from bytes equals one opened from its file; strided and BGR frames equal their
  contiguous RGB copies; intrinsics given at the frames' size are scaled as the tools scale them;
* refusals are DvoError with the runtime's status and message; bad arrays are ValueError before
  the runtime is called; a closed session or model is refused;
* the installed package (cmake --install) imports from its prefix and finds its library there.
"""
import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest

import dvo_ctypes

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
GOLDEN = os.path.join(ROOT, "tests", "golden")
MANIFEST = json.load(open(os.path.join(GOLDEN, "manifest.json")))
W, H = MANIFEST["width"], MANIFEST["height"]
TRAINED = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.dvo")
PARITY = 1e-4  # relative L2, the C++ parity tests' budget


@pytest.fixture(scope="module")
def dvo():
    from conftest import require_file
    require_file(dvo_ctypes.LIBRARY, "libdvo.so")
    import dvo as package
    return package


def golden_frames():
    return [np.fromfile(os.path.join(GOLDEN, f), dtype=np.uint8).reshape(H, W, 3) for f in MANIFEST["frames"]]


def rel_l2(a, b):
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("case", MANIFEST["cases"], ids=[c["name"] for c in MANIFEST["cases"]])
def test_golden_models_give_the_pytorch_outputs_and_the_c_apis(dvo, case):
    path = os.path.join(GOLDEN, case["model"])
    frames = golden_frames()
    expected = np.fromfile(os.path.join(GOLDEN, case["expected"]), dtype="<f4").reshape(len(frames), -1)
    with dvo.Model(path) as m, dvo.Session(m, threads=2, pose_symmetric=False) as s:
        got = [s.push(f) for f in frames]
        stats = s.stats
    assert stats["frames"] == stats["encoder_runs"] == len(frames)
    for i, r in enumerate(got):
        assert r.depth.shape == (H, W) and r.depth.dtype == np.float32
        assert rel_l2(r.depth, expected[i, :W * H]) <= PARITY, (case["name"], i)
        if i > 0:
            assert rel_l2(r.pose6, expected[i, W * H:W * H + 6]) <= PARITY, (case["name"], i)
        assert r.is_first_frame == (i == 0) and r.frame_index == i
    lib = dvo_ctypes.load()
    with dvo_ctypes.Model(lib, path) as cm, dvo_ctypes.Session(cm, 2, pose_symmetric=False) as cs:
        for f, r in zip(frames, got):
            c = cs.push(f)
            np.testing.assert_array_equal(r.depth, c.depth)
            np.testing.assert_array_equal(r.pose, c.pose)


def test_bytes_strides_and_bgr_give_the_same_outputs(dvo):
    frames = golden_frames()
    path = os.path.join(GOLDEN, MANIFEST["cases"][0]["model"])
    with dvo.Model(path) as m, dvo.Session(m) as s:
        plain = [s.push(f) for f in frames]
    data = open(path, "rb").read()
    # A frame inside a wider buffer (row stride 3 * (W + 7) bytes), and one reversed to BGR.
    wide = np.zeros((H, W + 7, 3), np.uint8)
    with dvo.Model(data) as m, dvo.Session(m) as s, dvo.Session(m, pixel_format="bgr") as b:
        assert m.info.width == W and m.info.height == H
        for f, p in zip(frames, plain):
            wide[:, :W] = f
            view = wide[:, :W]
            assert not view.flags.c_contiguous
            np.testing.assert_array_equal(s.push(view).depth, p.depth)
            np.testing.assert_array_equal(b.push(np.ascontiguousarray(f[:, :, ::-1])).depth, p.depth)
    # A channel-reversed view (negative channel stride) is copied, not misread.
    with dvo.Model(data) as m, dvo.Session(m, pixel_format="bgr") as b:
        for f, p in zip(frames, plain):
            np.testing.assert_array_equal(b.push(f[:, :, ::-1]).depth, p.depth)


def test_resized_input_and_intrinsics_scale_as_the_tools_do(dvo):
    """Frames at 2x the model's size: the session resizes; intrinsics given at that size reach the
    runtime as fx * s, (c + 0.5) * s - 0.5 (tools/common/intrinsics.cc)."""
    with dvo.Model(TRAINED) as m:
        mw, mh = m.info.width, m.info.height
        k = (228.5, 229.0, 159.5, 127.5)
        with dvo.Session(m, input_size=(2 * mw, 2 * mh), intrinsics=k, pose_refine=True) as s:
            o = s.options
            assert (o.fx, o.fy) == pytest.approx((k[0] / 2, k[1] / 2))
            assert (o.cx, o.cy) == pytest.approx(((k[2] + 0.5) / 2 - 0.5, (k[3] + 0.5) / 2 - 0.5))
            rng = np.random.default_rng(3)
            a = rng.integers(0, 256, (2 * mh, 2 * mw, 3), dtype=np.uint8)
            first, second = s.push(a), s.push(a)
            assert first.depth.shape == (mh, mw) and first.pose_confidence == -1
            assert 0 <= second.pose_confidence <= 1
            assert np.allclose(second.pose, np.eye(4), atol=1e-6)  # the same frame twice
            assert s.stats["last_pose_refine_ms"] > 0


def test_self_check_confidence_is_returned(dvo):
    with dvo.Model(TRAINED) as m, dvo.Session(m, intrinsics=(114.25, 114.25, 79.5, 63.5), self_check=True) as s:
        rng = np.random.default_rng(4)
        f = rng.integers(0, 256, (m.info.height, m.info.width, 3), dtype=np.uint8)
        a, b = s.push(f), s.push(np.roll(f, 1, axis=1))
        assert a.quality == -1 and 0 <= b.quality <= 1
        assert b.confidence.shape == b.depth.shape and np.all((b.confidence >= 0) & (b.confidence <= 1))


def test_refusals_carry_the_status_and_the_runtimes_message(dvo, tmp_path):
    bad = tmp_path / "bad.dvo"
    bad.write_bytes(b"not a model" * 10)
    with pytest.raises(dvo.DvoError) as e:
        dvo.Model(str(bad))
    assert e.value.status_name == "DVO_ERROR_INVALID_MODEL" and str(bad) in str(e.value)
    with pytest.raises(dvo.DvoError) as e:
        dvo.Model(str(tmp_path / "missing.dvo"))
    assert e.value.status_name == "DVO_ERROR_IO"
    with dvo.Model(TRAINED) as m:
        with pytest.raises(dvo.DvoError) as e:
            dvo.Session(m, threads=0)
        assert e.value.status_name == "DVO_ERROR_INVALID_ARGUMENT" and "num_threads" in e.value.message
        with pytest.raises(dvo.DvoError) as e:
            dvo.Session(m, pose_refine=True)  # no intrinsics
        assert "pose_refine" in e.value.message
        with pytest.raises(ValueError, match="kernels"):
            dvo.Model(TRAINED, kernels="sse9")
        s = dvo.Session(m)
        with pytest.raises(ValueError, match="uint8"):
            s.push(np.zeros((m.info.height, m.info.width, 3), np.float32))
        with pytest.raises(ValueError, match="the session takes"):
            s.push(np.zeros((m.info.height + 1, m.info.width, 3), np.uint8))
        s.close()
        with pytest.raises(ValueError, match="closed"):
            s.push(np.zeros((m.info.height, m.info.width, 3), np.uint8))


def test_sessions_run_on_threads_at_once(dvo):
    """ctypes releases the GIL during push: two sessions of one model on two threads give what
    each gives alone."""
    rng = np.random.default_rng(5)
    with dvo.Model(TRAINED) as m:
        frames = [rng.integers(0, 256, (m.info.height, m.info.width, 3), dtype=np.uint8) for _ in range(4)]
        with dvo.Session(m, threads=1) as s:
            alone = [s.push(f).depth for f in frames]
        out = [None, None]

        def run(k):
            with dvo.Session(m, threads=1) as s:
                out[k] = [s.push(f).depth for f in frames]

        threads = [threading.Thread(target=run, args=(k,)) for k in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for k in range(2):
            for a, b in zip(out[k], alone):
                np.testing.assert_array_equal(a, b)


def test_the_installed_package_finds_its_library(dvo, tmp_path):
    """cmake --install into a prefix: `import dvo` from prefix/lib/python3/dist-packages loads
    prefix's libdvo, not the build tree's."""
    build = dvo_ctypes.BUILD
    prefix = tmp_path / "prefix"
    r = subprocess.run(["cmake", "--install", build, "--prefix", str(prefix)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    site = prefix / "lib" / "python3" / "dist-packages"
    assert (site / "dvo" / "__init__.py").is_file() and (site / "dvo" / "_install.py").is_file()
    code = ("import dvo, dvo._capi as c, sys; lib = c.load(); print(c._LIBRARY._name); "
            f"m = dvo.Model({TRAINED!r}); print(m.info.name, dvo.version())")
    env = {k: v for k, v in os.environ.items() if k not in ("DVO_LIBRARY", "DVO_BUILD_DIR")}
    env["PYTHONPATH"] = str(site)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=str(tmp_path),
                       env=env)
    assert r.returncode == 0, r.stderr
    lib_path, info = r.stdout.splitlines()
    assert lib_path.startswith(str(prefix)), lib_path
    assert info.split()[0] == "crocodvo-small"
