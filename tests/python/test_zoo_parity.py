"""The bundled models through the real runtime against the PyTorch model they were converted from.

For every bundled .dvo whose PyTorch weights are reproducible (the random demo model: regenerated
by scripts/make_random_checkpoint.py; a trained model: its checkpoint ships next to it in
models/zoo/), the 24 frames of data/sample_stream are streamed through
crocodvo.stream.run_stream (PyTorch, the encoder once per frame as the runtime does) and through
libdvo.so (tests/python/dvo_ctypes.py), with the CPU's kernel family and with the reference one.
Every frame's depth map and pose must agree within the foundation's parity budget: relative L2
<= 1e-4 (docs/ARCHITECTURE.md, tests/cpp/test_parity.cc).
"""
import os
from typing import Callable, List, NamedTuple, Union

import numpy as np
import pytest

import dvo_ctypes
from test_quantize import BUNDLED_RANDOM, TRAINED_CHECKPOINT, TRAINED_DVO, random_zoo_checkpoint, sample_frames

PARITY = 1e-4


class ZooModel(NamedTuple):
    name: str
    dvo: str
    checkpoint: Union[str, Callable[[str], str]]  # a path, or a function writing one into a folder


ZOO: List[ZooModel] = [ZooModel("crocodvo-small-dpt-ad", BUNDLED_RANDOM, random_zoo_checkpoint),
                       ZooModel("crocodvo-small-trained", TRAINED_DVO, TRAINED_CHECKPOINT)]


def rel_l2(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, np.float64).ravel(), np.asarray(b, np.float64).ravel()
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12))


@pytest.fixture(scope="module")
def lib():
    from conftest import require_file
    require_file(dvo_ctypes.LIBRARY, "libdvo.so")
    return dvo_ctypes.load()


_REFERENCE = {}


def pytorch_outputs(zoo: ZooModel, folder: str, symmetric: bool = False):
    """PyTorch's stream outputs on the sample frames (computed once per model and head), with the
    paper's head or the runtime's antisymmetric pose (pose_symmetric)."""
    key = (zoo.name, symmetric)
    if key not in _REFERENCE:
        import torch

        from conftest import require_file
        from crocodvo import model_from_training_checkpoint
        from crocodvo.stream import run_stream
        ckpt = zoo.checkpoint(folder) if callable(zoo.checkpoint) else zoo.checkpoint
        require_file(ckpt, zoo.name + " checkpoint")
        torch.set_num_threads(2)
        model = model_from_training_checkpoint(ckpt)
        frames = sample_frames()
        _REFERENCE[key] = (frames, run_stream(model, frames, model.cfg, symmetric=symmetric))
    return _REFERENCE[key]


@pytest.mark.parametrize("symmetric", [False, True], ids=["paper-head", "symmetric"])
@pytest.mark.parametrize("family", ["auto", "reference"])
@pytest.mark.parametrize("zoo", ZOO, ids=[z.name for z in ZOO])
def test_runtime_matches_pytorch(zoo, family, symmetric, lib, tmp_path):
    from conftest import require_file
    require_file(zoo.dvo, zoo.name + " .dvo")
    frames, ref = pytorch_outputs(zoo, str(tmp_path), symmetric)
    with dvo_ctypes.Model(lib, zoo.dvo, None if family == "auto" else family) as m, \
            dvo_ctypes.Session(m, 2, pose_symmetric=symmetric) as s:
        got = [s.push(f) for f in frames]
    worst_depth = worst_pose = 0.0
    for i, (r, g) in enumerate(zip(ref, got)):
        d = rel_l2(g.depth, r.depth[0, 0].numpy())
        p = rel_l2(g.pose, r.pose[0].numpy())
        worst_depth, worst_pose = max(worst_depth, d), max(worst_pose, p)
        assert d <= PARITY, f"frame {i}: depth relative L2 {d:.2e}"
        assert p <= PARITY, f"frame {i}: pose relative L2 {p:.2e}"
        if i > 0:
            assert rel_l2(g.pose6, r.pose6[0].numpy()) <= PARITY, f"frame {i}: pose6"
    print(f"\n[zoo parity] {zoo.name} ({family}, {'symmetric' if symmetric else 'paper head'}): {len(frames)} frames, "
          f"worst depth rel L2 {worst_depth:.2e}, "
          f"pose {worst_pose:.2e}")
