"""The hand-written ONNX int8 rewrite of bench/peers/quantize_onnx.py, on the tiny model exported in
pair form (bench/peers/export_onnx.py): no float MatMul with a constant weight is left, every such
MatMul became DynamicQuantizeLinear + MatMulInteger + Cast + Mul, and the rewritten graph's outputs,
run by ONNX Runtime 1.30 (onnxruntime-node), stay close to the float graph's and to PyTorch's.

Needs python3-onnx (scripts/setup.sh installs it) and onnxruntime-node in bench/peers/node_modules:
bench/peers/run.sh installs it; if it is missing this test installs it with npm, and fails with
the reason when that install fails (no network, no npm).
"""
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PEERS = os.path.join(ROOT, "bench", "peers")
if PEERS not in sys.path:
    sys.path.insert(0, PEERS)

import peerlib  # noqa: E402

try:
    import onnx
    from onnx import TensorProto, numpy_helper
except ImportError:  # a clear failure, not a skip: setup.sh installs it
    onnx = None


def require_onnx():
    if onnx is None:
        pytest.fail("the onnx Python package is missing: apt-get install python3-onnx (scripts/setup.sh)")


def ensure_onnxruntime_node():
    """bench/peers/node_modules/onnxruntime-node, installed with npm if missing."""
    mod = os.path.join(PEERS, "node_modules", "onnxruntime-node", "package.json")
    if os.path.exists(mod):
        return
    for tool in ("node", "npm"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is not on PATH: onnxruntime-node cannot be installed (apt-get install nodejs npm)")
    r = subprocess.run(["npm", "install", "--ignore-scripts", "--no-package-lock", "--no-audit", "--no-fund"],
                       cwd=PEERS, capture_output=True, text=True, timeout=600)
    if r.returncode != 0 or not os.path.exists(mod):
        tail = " ".join((r.stderr or r.stdout).split())[-600:]
        pytest.fail(f"npm install of onnxruntime-node@1.30.0 into {PEERS}/node_modules failed "
                    f"(rc {r.returncode}; network needed once): {tail}")


def ort_outputs(path, w, h, inputs_bin, tmp_path, tag):
    out = tmp_path / f"{tag}.bin"
    r = subprocess.run(["node", os.path.join(PEERS, "run_ort.js"), "--model", str(path), "--res", f"{w}x{h}",
                        "--check", str(inputs_bin), "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"run_ort.js failed on {path}: {r.stderr}"
    return peerlib.read_f32(str(out), w * h, 6)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    require_onnx()
    from export_onnx import export
    from crocodvo.config import get_config
    from crocodvo.model import CroCoDVO, randomize_for_tests

    tmp = tmp_path_factory.mktemp("onnx_int8")
    cfg = get_config("crocodvo-tiny", "dvo+dpt+ad")
    model = randomize_for_tests(CroCoDVO(cfg), 2).eval()
    path = tmp / "tiny.onnx"
    export(model, cfg, str(path))
    return cfg, model, path, tmp


def constant_source(name, inits, producers):
    while name not in inits:
        node = producers.get(name)
        if node is None or node.op_type != "Identity":
            return None
        name = node.input[0]
    return name


@pytest.fixture(scope="module")
def quantized(exported):
    """(the float weights MatMuls read before, rewritten model, MatMuls rewritten, its path)."""
    from quantize_onnx import float_weight_matmuls, quantize_matmuls

    _, _, path, tmp = exported
    m = onnx.load(str(path))
    inits = {t.name for t in m.graph.initializer}
    producers = {o: n for n in m.graph.node for o in n.output}
    weights = [constant_source(n.input[1], inits, producers) for n in m.graph.node if n.op_type == "MatMul"]
    weights = [w for w in weights if w]
    assert float_weight_matmuls(m) == len(weights)
    q, rewritten = quantize_matmuls(m)
    q_path = tmp / "tiny_int8.onnx"
    onnx.save(q, str(q_path))
    return weights, q, rewritten, q_path


def test_rewrite_leaves_no_float_weight_matmul(exported, quantized):
    from quantize_onnx import float_weight_matmuls

    cfg = exported[0]
    weights, q, rewritten, _ = quantized
    before = len(weights)
    # Per frame: 6 Linear per encoder block (qkv, proj, fc1, fc2, adapter down/up), two frames;
    # decoder_embed twice; 10 per decoder block; pose fc1, fc2.
    assert before == 2 * 6 * cfg.enc_depth + 2 + 10 * cfg.dec_depth + 2
    onnx.checker.check_model(q)
    assert rewritten == before
    assert float_weight_matmuls(q) == 0
    # Independent scan: no MatMul reads a float constant, directly or through Identity.
    inits = {t.name: t for t in q.graph.initializer}
    producers = {o: n for n in q.graph.node for o in n.output}
    for n in q.graph.node:
        if n.op_type == "MatMul":
            src = constant_source(n.input[1], inits, producers)
            assert src is None, f"{n.name} still multiplies by the constant {src}"
    ops = [n.op_type for n in q.graph.node]
    assert ops.count("MatMulInteger") == rewritten
    assert ops.count("Cast") >= rewritten
    # Weights int8 [K, N], one scale and one zero point per output column.
    for n in q.graph.node:
        if n.op_type == "MatMulInteger":
            w = inits[n.input[1]]
            assert w.data_type == TensorProto.INT8 and len(w.dims) == 2
            assert list(inits[n.input[3]].dims) == [w.dims[1]]
            assert not numpy_helper.to_array(inits[n.input[3]]).any()
    # No float weight of a rewritten MatMul is kept in the file.
    kept = set(weights) & {t.name for t in q.graph.initializer}
    assert not kept, kept


def test_weight_quantisation_is_symmetric_per_column():
    from quantize_onnx import quantize_weight

    rng = np.random.default_rng(0)
    w = rng.normal(size=(40, 7)).astype(np.float32) * np.arange(1, 8, dtype=np.float32)
    w[:, 3] = 0
    for qmax in (127, 63):
        q, s = quantize_weight(w, qmax)
        assert q.dtype == np.int8 and s.shape == (7,)
        assert np.abs(q).max(axis=0)[[0, 1, 2, 4, 5, 6]].tolist() == [qmax] * 6
        assert not q[:, 3].any() and s[3] == 1.0
        assert np.abs(q * s - w).max() <= s.max() / 2 + 1e-6
    with pytest.raises(ValueError):
        quantize_weight(w, 128)


def test_weight_range_is_reduced_only_where_int8_dot_products_saturate():
    from quantize_onnx import default_weight_range

    assert default_weight_range("x86_64", {"avx2", "fma"}) == 63
    assert default_weight_range("x86_64", {"avx2", "avx512f", "avx512_vnni"}) == 127
    assert default_weight_range("x86_64", {"avx2", "avx_vnni"}) == 127
    assert default_weight_range("aarch64", set()) == 127


def test_int8_graph_runs_close_to_float(exported, quantized, tmp_path):
    ensure_onnxruntime_node()
    cfg, model, path, _ = exported
    q_path = quantized[3]
    w, h = cfg.img_width, cfg.img_height
    cur, prev = peerlib.make_inputs(w, h, seed=5)
    with torch.inference_mode():
        ref = model(cur, prev)
    inputs = tmp_path / "inputs.bin"
    peerlib.write_f32(str(inputs), cur.numpy(), prev.numpy())
    d32, p32 = ort_outputs(path, w, h, inputs, tmp_path, "fp32")
    d8, p8 = ort_outputs(q_path, w, h, inputs, tmp_path, "int8")
    # The float graph is the PyTorch model.
    assert peerlib.rel_l2(d32, ref.depth.numpy()) < 1e-4
    assert peerlib.rel_l2(p32, ref.pose6.numpy()) < 1e-4
    # int8 weights and activations: close to the float graph, and not identical (it did quantise).
    dd, dp = peerlib.rel_l2(d8, d32), peerlib.rel_l2(p8, p32)
    assert 0 < dd < 0.05, dd
    assert 0 < dp < 0.05, dp
    assert np.all(np.isfinite(d8)) and d8.min() >= cfg.min_depth * 0.999 and d8.max() <= cfg.max_depth * 1.001


# ---- the Convs too, and the stream form ---------------------------------------------------------

@pytest.fixture(scope="module")
def conv_quantized(exported, quantized):
    """The MatMul rewrite, then every constant-weight Conv to ConvInteger (quantize_convs)."""
    from quantize_onnx import float_weight_convs, quantize_convs

    _, _, path, tmp = exported
    m = onnx.load(str(path))
    before = float_weight_convs(m)
    q = onnx.load(str(quantized[3]))
    q, rewritten = quantize_convs(q)
    q_path = tmp / "tiny_int8_convs.onnx"
    onnx.save(q, str(q_path))
    return before, q, rewritten, q_path


def test_conv_rewrite_leaves_no_float_weight_conv(exported, conv_quantized):
    from quantize_onnx import float_weight_convs

    cfg = exported[0]
    before, q, rewritten, _ = conv_quantized
    onnx.checker.check_model(q)
    # The patch embedding (a 16x16 stride-16 Conv, once per frame) and the DPT head's convolutions
    # (1x1 and 3x3): act_postprocess 4 + 1, layer_rn 4, the residual units 2 x 2 per refinenet
    # (one unit in refinenet4: 14), out_conv 4, head 3.
    assert before == 2 + 4 + 1 + 4 + 14 + 4 + 3
    assert rewritten == before and float_weight_convs(q) == 0
    inits = {t.name: t for t in q.graph.initializer}
    ops = [n.op_type for n in q.graph.node]
    assert ops.count("ConvInteger") == rewritten and ops.count("ConvTranspose") == 2
    for n in q.graph.node:
        if n.op_type == "ConvInteger":
            w = numpy_helper.to_array(inits[n.input[1]])
            assert w.dtype == np.int8 and w.ndim == 4
            # Symmetric per output channel: each channel's largest |q| is the range's end.
            assert (np.abs(w.reshape(w.shape[0], -1)).max(axis=1) == 127).all()
            assert numpy_helper.to_array(inits[n.input[3]]).item() == 0


def test_int8_conv_graph_runs_close_to_float(exported, conv_quantized, tmp_path):
    ensure_onnxruntime_node()
    cfg, model, path, _ = exported
    w, h = cfg.img_width, cfg.img_height
    cur, prev = peerlib.make_inputs(w, h, seed=6)
    inputs = tmp_path / "inputs.bin"
    peerlib.write_f32(str(inputs), cur.numpy(), prev.numpy())
    d32, p32 = ort_outputs(path, w, h, inputs, tmp_path, "fp32")
    d8, p8 = ort_outputs(conv_quantized[3], w, h, inputs, tmp_path, "int8c")
    dd, dp = peerlib.rel_l2(d8, d32), peerlib.rel_l2(p8, p32)
    assert 0 < dd < 0.05, dd
    assert 0 < dp < 0.05, dp


def test_stream_form_equals_the_pair_model(exported, tmp_path):
    """The encoder graph and the decoder graph, run as a stream (prev encoded, then cur, then the
    decoder on cur's tokens and hooks and prev's tokens), give the pair model's outputs."""
    ensure_onnxruntime_node()
    from export_onnx import encoder_hooks, export_stream
    cfg, model, _, _ = exported
    enc, dec = tmp_path / "enc.onnx", tmp_path / "dec.onnx"
    export_stream(model, cfg, str(enc), str(dec))
    names = [i.name for i in onnx.load(str(dec)).graph.input]
    assert names == ["enc_cur", "enc_prev"] + [f"hook{i}" for i in encoder_hooks(cfg)]
    w, h = cfg.img_width, cfg.img_height
    cur, prev = peerlib.make_inputs(w, h, seed=7)
    with torch.inference_mode():
        ref = model(cur, prev)
    inputs = tmp_path / "inputs.bin"
    peerlib.write_f32(str(inputs), cur.numpy(), prev.numpy())
    out = tmp_path / "stream.bin"
    r = subprocess.run(["node", os.path.join(PEERS, "run_ort.js"), "--encoder", str(enc), "--decoder", str(dec),
                        "--res", f"{w}x{h}", "--check", str(inputs), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    depth, pose6 = peerlib.read_f32(str(out), w * h, 6)
    assert peerlib.rel_l2(depth, ref.depth.numpy()) < 1e-4
    assert peerlib.rel_l2(pose6, ref.pose6.numpy()) < 1e-4
    # The pose reads both frames: swapping them changes it (prev really is the first frame pushed).
    with torch.inference_mode():
        swapped = model(prev, cur)
    assert peerlib.rel_l2(pose6, swapped.pose6.numpy()) > 1e-2
