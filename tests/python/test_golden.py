"""The committed golden parity set (tests/golden) is reproducible and meaningful.

* regenerating it (tests/golden/make_golden.py into a temporary folder) gives byte-identical
  frames and model.dvo files (the converter is deterministic) and expected outputs equal within
  relative L2 1e-6. The expected outputs are the float64 evaluation rounded to float32, which
  is the same on every CPU (float32 PyTorch is not: its sum order, and so a pose head's cancelling
  sums, depend on the CPU; two machines' float32 poses were 1.02e-6 apart);
* every committed model.dvo, loaded back into the PyTorch reference, reproduces its committed
  expected.bin (the file and the outputs belong together): in float64 within 1e-6, and in
  float32 within the fp32 parity budget that the C++ runtime is held to (1e-4);
* the committed outputs are not trivial.
"""
from __future__ import annotations

import importlib.util
import json
import os
import sys

import numpy as np
import pytest
import torch
from torch import nn

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
GOLDEN = os.path.join(ROOT, "tests", "golden")
for p in (os.path.join(ROOT, "models"), os.path.join(ROOT, "converter")):
    if p not in sys.path:
        sys.path.insert(0, p)

import dvo_format  # noqa: E402
from crocodvo.config import config_from_dict  # noqa: E402
from crocodvo.model import CroCoDVO  # noqa: E402
from crocodvo.stream import run_stream  # noqa: E402

REL_L2 = 1e-6
FP32_PARITY = 1e-4   # the foundation's fp32 budget, as tests/cpp/test_parity.cc


def _load_make_golden():
    spec = importlib.util.spec_from_file_location("make_golden", os.path.join(GOLDEN, "make_golden.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _manifest(d):
    with open(os.path.join(d, "manifest.json")) as f:
        return json.load(f)


COMMITTED = _manifest(GOLDEN)
W, H = COMMITTED["width"], COMMITTED["height"]
PER_FRAME = W * H + 6 + 16


def _expected(d, case):
    e = np.fromfile(os.path.join(d, case["expected"]), dtype="<f4")
    assert e.size == len(COMMITTED["frames"]) * PER_FRAME, case["name"]
    e = e.reshape(len(COMMITTED["frames"]), PER_FRAME)
    return e[:, :W * H], e[:, W * H:W * H + 6], e[:, W * H + 6:].reshape(-1, 4, 4)


def _frames(d):
    return [np.fromfile(os.path.join(d, f), dtype=np.uint8).reshape(H, W, 3) for f in _manifest(d)["frames"]]


def _rel_l2(a, b):
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    nb = np.linalg.norm(b)
    return np.linalg.norm(a - b) / nb if nb > 0 else np.linalg.norm(a)


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("golden"))
    _load_make_golden().make_golden(out, quiet=True)
    return out


def test_manifest_and_frames_regenerate_identically(regenerated):
    assert _manifest(regenerated) == COMMITTED
    for f in COMMITTED["frames"]:
        a = open(os.path.join(regenerated, f), "rb").read()
        assert a == open(os.path.join(GOLDEN, f), "rb").read(), f
        assert len(a) == W * H * 3


@pytest.mark.parametrize("case", COMMITTED["cases"], ids=lambda c: c["name"])
def test_model_file_is_byte_identical(regenerated, case):
    a = open(os.path.join(regenerated, case["model"]), "rb").read()
    b = open(os.path.join(GOLDEN, case["model"]), "rb").read()
    assert len(a) == len(b) and a == b, case["name"]


@pytest.mark.parametrize("case", COMMITTED["cases"], ids=lambda c: c["name"])
def test_expected_outputs_reproduce(regenerated, case):
    new, old = _expected(regenerated, case), _expected(GOLDEN, case)
    for part, a, b in zip(("depth", "pose6", "pose"), new, old):
        for i in range(a.shape[0]):
            assert _rel_l2(a[i], b[i]) <= REL_L2, f"{case['name']} frame {i} {part}"


def _model_from_dvo(path):
    """The PyTorch reference with the .dvo file's weights (stored layouts undone by hand)."""
    f = dvo_format.read_dvo(path)
    cfg = config_from_dict(f.config_dict())
    model = CroCoDVO(cfg).eval()
    kinds = {}
    for name, m in model.named_modules():
        if isinstance(m, nn.ConvTranspose2d):
            kinds[name + ".weight"] = (3, 2, 0, 1)   # [kh, kw, O, I] -> [I, O, kh, kw]
        elif isinstance(m, nn.Conv2d):
            kinds[name + ".weight"] = (0, 3, 1, 2)   # OHWI -> OIHW
    sd = {k: torch.from_numpy(np.array(v)).permute(*kinds[k]) if k in kinds else torch.from_numpy(np.array(v))
          for k, v in f.tensors.items()}
    model.load_state_dict(sd, strict=True)
    return cfg, model


def _assert_outputs_match(outs, case, budget, what):
    depth, pose6, pose = _expected(GOLDEN, case)
    assert len(outs) == depth.shape[0]
    for i, o in enumerate(outs):
        assert o.depth.dtype == o.pose6.dtype == o.pose.dtype
        assert _rel_l2(o.depth[0, 0].numpy(), depth[i].reshape(H, W)) <= budget, (case["name"], what, i, "depth")
        assert _rel_l2(o.pose6[0].numpy(), pose6[i]) <= budget, (case["name"], what, i, "pose6")
        assert _rel_l2(o.pose[0].numpy(), pose[i]) <= budget, (case["name"], what, i, "pose")


@pytest.mark.parametrize("case", COMMITTED["cases"], ids=lambda c: c["name"])
def test_committed_model_reproduces_committed_outputs(case):
    cfg, model = _model_from_dvo(os.path.join(GOLDEN, case["model"]))
    assert (cfg.variant, cfg.pos_embed) == (case["variant"], case["pos_embed"])
    assert (cfg.img_width, cfg.img_height) == (W, H) and case["depth_floats"] == W * H
    frames = _frames(GOLDEN)
    outs32 = run_stream(model, frames, cfg)
    assert outs32[0].depth.dtype == torch.float32
    _assert_outputs_match(outs32, case, FP32_PARITY, "float32")
    outs64 = run_stream(model.double(), frames, cfg)
    assert outs64[0].depth.dtype == torch.float64
    _assert_outputs_match(outs64, case, REL_L2, "float64")


def test_committed_outputs_are_not_trivial():
    frames = _frames(GOLDEN)
    assert all(f.std() > 5 for f in frames)
    assert np.abs(frames[1].astype(int) - frames[0]).mean() > 0.5        # the camera moves
    depths = []
    for case in COMMITTED["cases"]:
        depth, pose6, pose = _expected(GOLDEN, case)
        assert np.isfinite(depth).all() and np.isfinite(pose6).all() and np.isfinite(pose).all()
        for i in range(depth.shape[0]):
            d = depth[i]
            assert d.std() > 1e-3 * d.mean(), (case["name"], i)          # depth not constant
            assert len(np.unique(d)) > 100, (case["name"], i)
            assert d.min() > 0
        # Frame 0: identity by contract; later frames: a real relative pose.
        assert np.all(pose6[0] == 0) and np.array_equal(pose[0], np.eye(4, dtype=np.float32))
        for i in range(1, depth.shape[0]):
            assert np.abs(pose6[i]).max() > 1e-4, (case["name"], i)
            assert np.abs(pose[i] - np.eye(4)).max() > 1e-4, (case["name"], i)
            assert np.allclose(pose[i][3], [0, 0, 0, 1])
            R = pose[i][:3, :3].astype(np.float64)
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-5)
        assert not np.array_equal(depth[1], depth[2])
        depths.append(depth[1])
    # Different variants / embeddings give different depth maps.
    for i in range(len(depths)):
        for j in range(i + 1, len(depths)):
            assert not np.allclose(depths[i], depths[j]), (COMMITTED["cases"][i]["name"], COMMITTED["cases"][j]["name"])


def test_every_variant_and_embedding_is_covered():
    have = {(c["variant"], c["pos_embed"]) for c in COMMITTED["cases"]}
    for v in ("dvo", "dvo+ad", "dvo+dpt", "dvo+dpt+ad", "dvo-dpt(e)"):
        assert (v, "cosine") in have and (v, "RoPE100") in have, v
