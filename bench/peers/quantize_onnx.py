#!/usr/bin/env -S /usr/bin/python3
"""Dynamic int8 quantisation of an ONNX graph's weight MatMuls, written out by hand.

    quantize_onnx.py IN.onnx -o OUT.onnx [--convs] [--weight-range 63|127]

Every MatMul whose second input B is a constant 2-D float initializer [K, N] (the exported Linear
layers: qkv, proj, MLP, adapters, decoder_embed, the pose and linear depth heads) becomes

    A (float) --DynamicQuantizeLinear--> A_q (uint8), A_scale, A_zp
    MatMulInteger(A_q, B_q, A_zp, B_zp) -> int32          B_q int8 [K, N], B_zp int8 zeros [N]
    Cast(to float) -> Mul(., Mul(A_scale, B_scale)) -> the MatMul's output    B_scale float [N]

the form ONNX Runtime's own quantize_dynamic emits (per-channel, signed weights), which its graph
optimiser fuses into DynamicQuantizeMatMul / MatMulIntegerToFloat. Weights are symmetric per output
column: B_scale[n] = max_k |B[k, n]| / Q, B_q = round(B / B_scale) clipped to [-Q, Q], Q = 127 by
default. On an x86-64 CPU without VNNI, Q = 63 (7-bit weights, what ONNX Runtime's quantiser calls
reduce_range): there its u8 x s8 kernels add pairs of products in 16 bits, which saturates at
255 * 127 * 2 and took the tiny model's int8 graph 0.24 (relative L2) from its float graph on an
AVX2-only AMD EPYC, within 0.05 with Q = 63 (docs/RELIABILITY.md). --weight-range overrides it.
Activations are quantised per tensor at run time (uint8, asymmetric); an activation read by several
MatMuls (e.g. projk and projv of the same memory) is quantised once. Attention products (both
inputs computed) stay float. With --convs (quantize_convs) every Conv with a constant weight
becomes DynamicQuantizeLinear + ConvInteger (int8 weights per output channel) + Cast + Mul (+ Add
of the bias) as well; transposed convolutions stay float.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Dict, Tuple


def _onnx():
    try:
        import onnx
    except ImportError:
        raise SystemExit("quantize_onnx: the onnx package is missing (apt-get install python3-onnx)")
    return onnx


def _cpu_flags() -> set:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def default_weight_range(machine: str = None, flags: set = None) -> int:
    """127, or 63 on an x86-64 CPU whose int8 dot products saturate (no AVX-512 VNNI, no AVX-VNNI)."""
    import platform
    machine = platform.machine() if machine is None else machine
    if machine not in ("x86_64", "AMD64"):
        return 127
    flags = _cpu_flags() if flags is None else flags
    return 127 if {"avx512_vnni", "avx_vnni"} & flags else 63


def quantize_weight(w, qmax: int = 127):
    """[K, N] float -> (int8 [K, N], float32 scale [N]): symmetric per output column in [-qmax, qmax]."""
    import numpy as np
    if not 1 <= qmax <= 127:
        raise ValueError(f"quantize_weight: qmax {qmax} is not in 1..127")
    w = np.asarray(w, dtype=np.float32)
    amax = np.abs(w).max(axis=0)
    scale = np.where(amax > 0, amax / float(qmax), 1.0).astype(np.float32)
    q = np.clip(np.rint(w / scale), -qmax, qmax).astype(np.int8)
    return q, scale


def _constant_source(name: str, inits, producers):
    """The initializer a tensor is, directly or through Identity nodes (the exporter inserts an
    Identity for each further use of a shared weight, e.g. the encoder run on the second frame)."""
    seen = 0
    while name not in inits:
        node = producers.get(name)
        if node is None or node.op_type != "Identity" or seen > 16:
            return None
        name = node.input[0]
        seen += 1
    return name


def _namer(graph, inits, producers):
    """fresh(base): a tensor or node name not yet in the graph."""
    names = set(inits) | set(producers) | {i.name for i in graph.input}

    def fresh(base: str) -> str:
        k, name = 0, base
        while name in names:
            k += 1
            name = f"{base}_{k}"
        names.add(name)
        return name
    return fresh


def _finish(model, inits, new_nodes, new_inits) -> None:
    """Installs a rewrite's nodes (the live ones) and the initializers they use."""
    graph = model.graph
    del graph.node[:]
    graph.node.extend(_live_nodes(new_nodes, {o.name for o in graph.output}))
    used = {i for n in graph.node for i in n.input}
    kept = [t for t in list(graph.initializer) + new_inits if t.name in used]
    del graph.initializer[:]
    graph.initializer.extend(kept)
    # Graph inputs that duplicate removed initializers (older exporters list them): drop them too.
    for i in [i for i in graph.input if i.name in inits and i.name not in used]:
        graph.input.remove(i)
    # DynamicQuantizeLinear needs opset 11+ of the default domain.
    for op in model.opset_import:
        if op.domain in ("", "ai.onnx") and op.version < 11:
            op.version = 11


def quantize_matmuls(model, weight_range: int = None):
    """Rewrites `model` (an onnx.ModelProto) in place; returns (model, number of MatMuls rewritten).

    weight_range: the weights' Q (None: default_weight_range() of this machine)."""
    qmax = default_weight_range() if weight_range is None else weight_range
    _onnx()
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper

    graph = model.graph
    inits = {t.name: t for t in graph.initializer}
    producers = {o: n for n in graph.node for o in n.output}
    fresh = _namer(graph, inits, producers)

    new_nodes, new_inits = [], []
    quantized_acts: Dict[str, Tuple[str, str, str]] = {}
    quantized_weights: Dict[str, Tuple[str, str, str]] = {}
    rewritten = 0
    for node in graph.node:
        src = None
        if node.op_type == "MatMul" and len(node.input) == 2:
            src = _constant_source(node.input[1], inits, producers)
        t = inits.get(src) if src else None
        if t is None or t.data_type != TensorProto.FLOAT or len(t.dims) != 2:
            new_nodes.append(node)
            continue
        a = node.input[0]
        tag = node.name or node.output[0]
        if a not in quantized_acts:
            qa = (fresh(a + "_quantized"), fresh(a + "_scale"), fresh(a + "_zero_point"))
            new_nodes.append(helper.make_node("DynamicQuantizeLinear", [a], list(qa), name=fresh(tag + "_dql")))
            quantized_acts[a] = qa
        a_q, a_scale, a_zp = quantized_acts[a]
        if src not in quantized_weights:
            w_q, w_scale = quantize_weight(numpy_helper.to_array(t), qmax)
            qw = (fresh(src + "_quantized"), fresh(src + "_scale"), fresh(src + "_zero_point"))
            new_inits += [numpy_helper.from_array(w_q, qw[0]), numpy_helper.from_array(w_scale, qw[1]),
                          numpy_helper.from_array(np.zeros(w_q.shape[1], dtype=np.int8), qw[2])]
            quantized_weights[src] = qw
        b_q, b_scale, b_zp = quantized_weights[src]
        y_int, y_float, scale = fresh(tag + "_int32"), fresh(tag + "_float"), fresh(tag + "_scale_product")
        new_nodes += [
            helper.make_node("MatMulInteger", [a_q, b_q, a_zp, b_zp], [y_int], name=fresh(tag + "_matmulinteger")),
            helper.make_node("Mul", [a_scale, b_scale], [scale], name=fresh(tag + "_scales")),
            helper.make_node("Cast", [y_int], [y_float], to=TensorProto.FLOAT, name=fresh(tag + "_cast")),
            helper.make_node("Mul", [y_float, scale], [node.output[0]], name=fresh(tag + "_rescale")),
        ]
        rewritten += 1

    _finish(model, inits, new_nodes, new_inits)
    return model, rewritten


def quantize_convs(model, weight_range: int = None):
    """Rewrites every Conv of `model` whose weight W [O, I, kh, kw] is a constant float initializer
    (the patch embedding, the DPT head's 1x1 and 3x3 convolutions; transposed convolutions stay
    float) in place, the form
    ONNX Runtime's own quantize_dynamic gives a Conv:

        X --DynamicQuantizeLinear--> X_q (uint8), X_scale, X_zp
        ConvInteger(X_q, W_q, X_zp, 0) -> int32      W_q int8, symmetric per output channel
        Cast(to float) -> Mul(., X_scale * W_scale [1, O, 1, 1]) (-> Add(., B [1, O, 1, 1]))

    Returns (model, number of Convs rewritten). weight_range: as quantize_matmuls."""
    qmax = default_weight_range() if weight_range is None else weight_range
    _onnx()
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper

    graph = model.graph
    inits = {t.name: t for t in graph.initializer}
    producers = {o: n for n in graph.node for o in n.output}
    fresh = _namer(graph, inits, producers)

    new_nodes, new_inits = [], []
    quantized_acts: Dict[str, Tuple[str, str, str]] = {}
    rewritten = 0
    for node in graph.node:
        src = _constant_source(node.input[1], inits, producers) if node.op_type == "Conv" else None
        t = inits.get(src) if src else None
        group = next((a.i for a in node.attribute if a.name == "group"), 1)
        if t is None or t.data_type != TensorProto.FLOAT or len(t.dims) != 4 or group != 1:
            new_nodes.append(node)
            continue
        a = node.input[0]
        tag = node.name or node.output[0]
        if a not in quantized_acts:
            qa = (fresh(a + "_quantized"), fresh(a + "_scale"), fresh(a + "_zero_point"))
            new_nodes.append(helper.make_node("DynamicQuantizeLinear", [a], list(qa), name=fresh(tag + "_dql")))
            quantized_acts[a] = qa
        a_q, a_scale, a_zp = quantized_acts[a]
        w = numpy_helper.to_array(t)
        w_q, w_scale = quantize_weight(w.reshape(w.shape[0], -1).T, qmax)   # per output channel
        w_q = np.ascontiguousarray(w_q.T.reshape(w.shape))
        wq, ws, wz = fresh(src + "_quantized"), fresh(src + "_scale"), fresh(src + "_zero_point")
        new_inits += [numpy_helper.from_array(w_q, wq),
                      numpy_helper.from_array(w_scale.reshape(1, -1, 1, 1), ws),
                      numpy_helper.from_array(np.zeros((), dtype=np.int8), wz)]
        y_int, y_float, scale = fresh(tag + "_int32"), fresh(tag + "_float"), fresh(tag + "_scale_product")
        attrs = {a_.name: helper.get_attribute_value(a_) for a_ in node.attribute if a_.name != "group"}
        has_bias = len(node.input) > 2 and node.input[2]
        scaled = fresh(tag + "_scaled") if has_bias else node.output[0]
        new_nodes += [
            helper.make_node("ConvInteger", [a_q, wq, a_zp, wz], [y_int], name=fresh(tag + "_convinteger"), **attrs),
            helper.make_node("Mul", [a_scale, ws], [scale], name=fresh(tag + "_scales")),
            helper.make_node("Cast", [y_int], [y_float], to=TensorProto.FLOAT, name=fresh(tag + "_cast")),
            helper.make_node("Mul", [y_float, scale], [scaled], name=fresh(tag + "_rescale")),
        ]
        if has_bias:
            bsrc = _constant_source(node.input[2], inits, producers)
            bias = numpy_helper.to_array(inits[bsrc]).reshape(1, -1, 1, 1).astype(np.float32)
            bn = fresh(bsrc + "_4d")
            new_inits.append(numpy_helper.from_array(bias, bn))
            new_nodes.append(helper.make_node("Add", [scaled, bn], [node.output[0]], name=fresh(tag + "_bias")))
        rewritten += 1

    _finish(model, inits, new_nodes, new_inits)
    return model, rewritten


def float_weight_convs(model) -> int:
    """Convs left whose weight is a constant float tensor (group 1)."""
    from onnx import TensorProto
    inits = {t.name: t for t in model.graph.initializer}
    producers = {o: n for n in model.graph.node for o in n.output}
    count = 0
    for n in model.graph.node:
        if n.op_type == "Conv":
            src = _constant_source(n.input[1], inits, producers)
            group = next((a.i for a in n.attribute if a.name == "group"), 1)
            if src is not None and inits[src].data_type == TensorProto.FLOAT and group == 1:
                count += 1
    return count


def _live_nodes(nodes, outputs):
    """Nodes (in order) that some graph output depends on: the Identity nodes of the replaced
    float weights fall away here."""
    needed = set(outputs)
    live = []
    for node in reversed(nodes):
        if any(o in needed for o in node.output):
            live.append(node)
            needed.update(i for i in node.input if i)
    return live[::-1]


def float_weight_matmuls(model) -> int:
    """MatMuls left whose B is a constant float matrix, directly or through Identity nodes (what
    the rewrite must leave none of)."""
    from onnx import TensorProto
    inits = {t.name: t for t in model.graph.initializer}
    producers = {o: n for n in model.graph.node for o in n.output}
    count = 0
    for n in model.graph.node:
        if n.op_type == "MatMul" and len(n.input) == 2:
            src = _constant_source(n.input[1], inits, producers)
            if src is not None and inits[src].data_type == TensorProto.FLOAT:
                count += 1
    return count


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("input")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--weight-range", type=int, choices=(63, 127), default=None,
                   help="the weights' Q (default: 63 on x86-64 without VNNI, else 127)")
    p.add_argument("--convs", action="store_true", help="quantise the Conv weights too (ConvInteger)")
    args = p.parse_args(argv)
    onnx = _onnx()
    model = onnx.load(args.input)
    total = sum(1 for n in model.graph.node if n.op_type == "MatMul")
    qmax = default_weight_range() if args.weight_range is None else args.weight_range
    model, n = quantize_matmuls(model, qmax)
    if args.convs:
        model, nc = quantize_convs(model, qmax)
        print(f"quantize_onnx: {nc} Convs rewritten to ConvInteger")
    onnx.checker.check_model(model)
    onnx.save(model, args.output)
    print(f"quantize_onnx: {args.output}: {n} of {total} MatMuls rewritten to int8 (weights in [-{qmax}, {qmax}]) "
          f"({total - n} with computed inputs stay float), {os.path.getsize(args.output) / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
