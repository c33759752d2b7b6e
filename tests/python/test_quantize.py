"""int8 / fp16 models (docs/QUANTIZATION.md): packed layouts, the runtime's accuracy budget, the
calibration CLI.

a. Packed layouts. The converter packs through libdvo_pack (converter/dvo_pack.cc), the runtime's
   own layouts (kernels/internal/layouts.h), for every family on any machine. On random weights
   of odd shapes its bytes must equal the element index formulas of each family's layout, as its
   kernels read them, transliterated below one element at a time; unpacking gives the weights
   back; and the family list the library reports is the schema's.

b. Accuracy budget. One checkpoint per entry of MODELS is converted to fp32, fp16 and int8 (the
   default recipe, dynamic activations) and the three files run through the real runtime
   (build/runtime/dist/libdvo.so, via dvo_ctypes.py) on the 24 frames of data/sample_stream, on
   the family the runtime picks here and on the reference family. Per frame, against the same
   family's fp32 run:
     int8  depth AbsRel mean|d - d32| / d32 <= 0.01; per frame pair (t-1, t) the relative pose's
           rotation difference angle(R^T R32) <= 0.05 deg and translation-direction difference
           angle(t, t32) <= 1 deg;
     fp16  depth AbsRel <= 1e-3 and pose6 relative L2 |p - p32| / |p32| <= 1e-3 (6 numbers,
           rx ry rz tx ty tz). (Not angles: a 1e-3 relative change of the translation turns its
           direction by up to 0.057 deg, so a 1e-3 deg budget would ask for 2e-5 relative.)
   The worst cases are printed (pytest -s) and recorded in docs/QUANTIZATION.md.

c. The CLI: dvo_convert --precision int8 --calibrate data/sample_stream/rgb --report R.json
   writes a per-layer report; its structure and its agreement with the file are checked, and the
   file (static activation scales) must meet the int8 budget of b in the runtime. The
   calibration frames are the evaluation frames here (in-sample).

Also: a model pre-packed with --pack for the runtime's family gives the same bits as the
reference-layout model packed at load, and one packed for another family is refused.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from typing import Callable, Dict, List, NamedTuple, Optional, Tuple, Union

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
for _p in (HERE, os.path.join(ROOT, "models"), os.path.join(ROOT, "converter")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import dvo_ctypes  # noqa: E402
import dvo_format  # noqa: E402
import dvo_packing  # noqa: E402

BUILD = dvo_ctypes.BUILD
CLI = os.path.join(ROOT, "converter", "dvo_convert")
SAMPLE = os.path.join(ROOT, "data", "sample_stream")
BUNDLED_RANDOM = os.path.join(ROOT, "models", "zoo", "crocodvo-small-dpt-ad.dvo")
# The bundled trained model (scripts/make_trained_model.sh) and its checkpoint.
TRAINED_CHECKPOINT = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.pth")
TRAINED_DVO = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.dvo")

# The budgets (docs/QUANTIZATION.md, "Accuracy budget").
INT8_DEPTH_ABSREL = 0.01
INT8_ROTATION_DEG = 0.05
INT8_TRANSLATION_DIR_DEG = 1.0
FP16_DEPTH_ABSREL = 1e-3
FP16_POSE6_REL_L2 = 1e-3


# ---- a. packed layouts ---------------------------------------------------------------------

SIMD_FAMILIES = dvo_packing.FAMILIES[1:]
# 64 x 128 is a whole number of every family's blocks (16 or 4 columns, 4 or 16 k); the others
# leave partial panels and k-groups, and 1 x 1 is the smallest layer.
PACK_SHAPES = [(1, 1), (7, 13), (33, 70), (65, 129), (64, 128)]


def _random_weights(dtype: str, n: int, k: int, seed: int):
    """Random weights as the converter produces them: (int8 q, f32 scales), (float16, None) or
    (float32, None)."""
    import dvo_quant
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((n, k)).astype(np.float32) / np.float32(math.sqrt(max(k, 1)))
    if dtype == "F32":
        return w, None
    if dtype == "I8":
        return dvo_quant.quantize_weight_rows(w)
    h = w.astype(np.float16)
    # Signed zero and a subnormal: arm_dotprod's max |w| compares half bit patterns.
    h.flat[0] = np.float16(-0.0)
    if h.size > 1:
        h.flat[h.size // 2] = np.float16(-3e-6)
    return h, None


def _a64(x: int) -> int:
    return (x + 63) // 64 * 64


def _formula_kmajor(w: np.ndarray, nr: int) -> bytes:
    """fp32 / fp16 panels of nr output columns, k-major: element (p, i, c) = W[p * nr + c][i]."""
    n, k = w.shape
    panels = (n + nr - 1) // nr
    out = np.zeros(_a64(panels * k * nr * w.itemsize) // w.itemsize, dtype=w.dtype.newbyteorder("<"))
    j, i = np.meshgrid(np.arange(n), np.arange(k), indexing="ij")
    out[((j // nr) * k + i) * nr + j % nr] = w
    return out.tobytes()


# fp32 panel widths (kernels/x86/avx2_f32.cc, vnni_f32.cc, kernels/arm/neon_f32.cc).
F32_PANEL = {"x86_avx2": 16, "x86_vnni": 32, "arm_neon": 16, "arm_dotprod": 16, "arm_i8mm": 16}


def _formula_pack(family: str, dtype: str, w: np.ndarray, scales: Optional[np.ndarray]) -> bytes:
    """The packed bytes built one element at a time from the index expressions the kernels read
    (kernels/x86/avx2_s8.cc, vnni_s8.cc, avx2_f16.cc; kernels/arm/neon_s8.cc, dotprod_s8.cc,
    neon_f16.cc, dotprod_f16.cc; their layouts in kernels/internal/layouts.h) and their byte
    counts."""
    def a64(x):
        return (x + 63) // 64 * 64
    n, k = w.shape
    if dtype == "F32":
        return _formula_kmajor(w, F32_PANEL[family])
    if dtype == "F16":
        p = (n + 15) // 16
        body = a64(p * k * 16 * 2)
        max_side = family in ("arm_dotprod", "arm_i8mm")   # arm_i8mm reads fp16 as arm_dotprod
        out = bytearray(body + (64 if max_side else 0))
        bits = np.ascontiguousarray(w, dtype="<f2").view("<u2")
        for j in range(n):
            pj, c = divmod(j, 16)
            for i in range(k):
                e = (pj * k + i) * 16 + c
                out[2 * e:2 * e + 2] = int(bits[j, i]).to_bytes(2, "little")
        if max_side:
            wmax = max(int(b) & 0x7FFF for b in bits.reshape(-1))
            out[body:body + 2] = wmax.to_bytes(2, "little")
        return bytes(out)
    q = np.asarray(w, dtype=np.int8)
    if family == "arm_neon":
        cols = 4
        p, blocks = (n + 3) // 4, (k + 15) // 16
        wbytes = p * blocks * 64

        def index(pj, c, i):
            return ((pj * blocks + i // 16) * 4 + c) * 16 + i % 16
    elif family == "arm_i8mm":   # 8-byte k-blocks, two columns' blocks side by side, 16 k per step
        cols = 16
        p, blocks = (n + 15) // 16, (k + 15) // 16 * 2
        wbytes = p * blocks * 128

        def index(pj, c, i):
            return ((pj * blocks + i // 8) * 16 + c) * 8 + i % 8
    else:   # 16-column panels of 4-byte k groups (arm_dotprod: a multiple of 4 groups)
        return _formula_s8_groups(w, scales, 16, col_sums=family == "x86_vnni",
                                  group_multiple=1 if family in ("x86_avx2", "x86_vnni") else 4)
    side = a64(p * cols * 4)
    out = bytearray(a64(wbytes) + side)
    for j in range(n):
        pj, c = divmod(j, cols)
        for i in range(k):
            out[index(pj, c, i)] = int(q[j, i]) & 0xFF
    off = a64(wbytes)
    for j in range(n):
        out[off + 4 * j:off + 4 * j + 4] = np.float32(scales[j]).tobytes()
    return bytes(out)


def _formula_s8_groups(w: np.ndarray, scales: np.ndarray, cols: int, col_sums: bool, group_multiple: int = 1) -> bytes:
    """int8 in panels of `cols` columns of 4-byte k groups, element (p, g, c, t) = W[p * cols + c][4 g + t]
    (kernels/x86/avx2_s8.cc, vnni_conv.cc, kernels/arm/dotprod_s8.cc, dotprod_conv.cc), the groups
    zero-padded to a multiple of `group_multiple`, then the column sums sum_k q when the kernel reads
    u8 activations, then the scales."""
    def a64(x):
        return (x + 63) // 64 * 64
    n, k = w.shape
    q = np.asarray(w, dtype=np.int8)
    p = (n + cols - 1) // cols
    groups = ((k + 3) // 4 + group_multiple - 1) // group_multiple * group_multiple
    wbytes, side = a64(p * groups * cols * 4), a64(p * cols * 4)
    out = bytearray(wbytes + side * (2 if col_sums else 1))
    for j in range(n):
        pj, c = divmod(j, cols)
        for i in range(k):
            out[((pj * groups + i // 4) * cols + c) * 4 + i % 4] = int(q[j, i]) & 0xFF
    off = wbytes
    if col_sums:
        for j in range(n):
            out[off + 4 * j:off + 4 * j + 4] = int(q[j].astype(np.int64).sum()).to_bytes(4, "little", signed=True)
        off += side
    for j in range(n):
        out[off + 4 * j:off + 4 * j + 4] = np.float32(scales[j]).tobytes()
    return bytes(out)


def test_packing_library_knows_the_schema_families():
    # The names and enum values the converter writes come from the schema (dvo.fb.Packing); the
    # library packs by kernels::Family. The two lists must be one.
    assert dvo_packing.library_families() == dvo_packing.FAMILIES
    assert dvo_packing.FAMILIES == ("reference", "x86_avx2", "x86_vnni", "arm_neon", "arm_dotprod", "arm_i8mm")


@pytest.mark.parametrize("shape", PACK_SHAPES, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("dtype", ["I8", "F16", "F32"])
@pytest.mark.parametrize("family", SIMD_FAMILIES)
def test_packing_equals_the_layouts_index_formulas(family, dtype, shape):
    n, k = shape
    w, scales = _random_weights(dtype, n, k, seed=7 * n + k)
    py = dvo_packing.pack(family, w, scales).tobytes()
    assert py == _formula_pack(family, dtype, w, scales)
    back, s = dvo_packing.unpack(family, dtype, np.frombuffer(py, np.uint8), n, k)
    assert np.array_equal(back.view(np.uint8), np.ascontiguousarray(w).view(np.uint8))
    if dtype == "I8":
        assert np.array_equal(s, scales)


# A convolution's OHWI weights are packed as the matrix [out_c][kernel * kernel * in_c_pad], the
# input channels of every tap zero-padded to the kernel's channel group (int8 on x86: one 4-byte
# vpmaddubsw group), in the layout its kernel reads (kernels/x86/avx2_conv.cc, vnni_conv.cc,
# kernels/arm/neon_conv.cc): (formula, channel group), None where the family reads the reference.
CONV_LAYOUTS = {
    ("x86_avx2", "F32"): (lambda w, s: _formula_kmajor(w, 16), 1),
    ("x86_avx2", "F16"): (lambda w, s: _formula_kmajor(w, 16), 1),
    ("x86_avx2", "I8"): (lambda w, s: _formula_pack("x86_avx2", "I8", w, s), 4),
    ("x86_vnni", "F32"): (lambda w, s: _formula_kmajor(w, 32), 1),
    ("x86_vnni", "F16"): (lambda w, s: _formula_kmajor(w, 32), 1),
    ("x86_vnni", "I8"): (lambda w, s: _formula_s8_groups(w, s, 32, col_sums=True), 4),
    ("arm_neon", "F32"): (lambda w, s: _formula_kmajor(w, 16), 1),
    ("arm_neon", "F16"): (lambda w, s: _formula_kmajor(w, 16), 1),
    ("arm_neon", "I8"): (lambda w, s: _formula_s8_groups(w, s, 16, col_sums=False), 4),
    ("arm_dotprod", "F32"): (lambda w, s: _formula_kmajor(w, 16), 1),
    ("arm_dotprod", "F16"): (lambda w, s: _formula_kmajor(w, 16), 1),
    ("arm_dotprod", "I8"): (lambda w, s: _formula_s8_groups(w, s, 16, col_sums=False), 4),
    ("arm_i8mm", "F32"): (lambda w, s: _formula_kmajor(w, 16), 1),
    ("arm_i8mm", "F16"): (lambda w, s: _formula_kmajor(w, 16), 1),
    ("arm_i8mm", "I8"): (lambda w, s: _formula_s8_groups(w, s, 16, col_sums=False), 4),
}
CONV_SHAPES = [(1, 3, 1), (5, 3, 7), (17, 3, 13), (33, 2, 6), (40, 3, 64)]   # (out_c, kernel, in_c)


@pytest.mark.parametrize("shape", CONV_SHAPES, ids=lambda s: f"{s[0]}x{s[1]}x{s[1]}x{s[2]}")
@pytest.mark.parametrize("dtype", ["I8", "F16", "F32"])
@pytest.mark.parametrize("family", SIMD_FAMILIES)
def test_conv_packing_equals_the_layouts_index_formulas(family, dtype, shape):
    out_c, kernel, in_c = shape
    w, scales = _random_weights(dtype, out_c, kernel * kernel * in_c, seed=11 * out_c + in_c)
    w = w.reshape(out_c, kernel, kernel, in_c)
    name = "depth_head.scratch.refinenet1.resConfUnit1.conv1.weight"
    assert dvo_packing.layer_kind(name, w.shape) == "conv"
    layout = CONV_LAYOUTS[(family, dtype)]
    if layout is None:   # kept in the reference layout: a file stores such a convolution plain
        assert dvo_packing.conv_packed_bytes(family, dtype, out_c, kernel, in_c) == 0
        assert dvo_packing.pack_tensor(family, name, w, scales) is None
        return
    formula, group = layout
    pad = (in_c + group - 1) // group * group
    padded = np.zeros((out_c, kernel, kernel, pad), dtype=w.dtype)
    padded[..., :in_c] = w
    packed = dvo_packing.pack_tensor(family, name, w, scales)
    assert packed.tobytes() == formula(padded.reshape(out_c, -1), scales)
    assert dvo_packing.tensor_packed_bytes(family, dtype, name, w.shape) == packed.size
    back, s = dvo_packing.unpack_tensor(family, dtype, name, w.shape, packed)
    assert np.array_equal(back.view(np.uint8), np.ascontiguousarray(w).view(np.uint8))
    if dtype == "I8":
        assert np.array_equal(s, scales)


# ---- b. the accuracy budget in the runtime -----------------------------------------------------

def random_zoo_checkpoint(folder: str) -> str:
    """The checkpoint scripts/make_zoo.sh converts into models/zoo/crocodvo-small-dpt-ad.dvo
    (same name, so the fp32 file is byte-identical to the bundled one)."""
    import importlib.util
    # Loaded from its file: scripts/ on sys.path would let its train.py / pretrain.py shadow modules.
    spec = importlib.util.spec_from_file_location("make_random_checkpoint",
                                                  os.path.join(ROOT, "scripts", "make_random_checkpoint.py"))
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    path = os.path.join(folder, "crocodvo-small-dpt-ad.pth")
    script.make_random_checkpoint(path, "crocodvo-small", "dvo+dpt+ad", None, 1)
    return path


class ModelCase(NamedTuple):
    name: str
    checkpoint: Union[str, Callable[[str], str]]  # a path, or a function writing one into a folder
    bundled: Optional[str] = None                 # the bundled .dvo its fp32 conversion must equal
    # convert() options of the int8 / fp16 files measured (None: the plain --precision recipe),
    # and extra dvo_convert arguments of the static-activation file of c.
    int8_options: Optional[Dict[str, object]] = None
    fp16_options: Optional[Dict[str, object]] = None
    static_args: Tuple[str, ...] = ()
    # The session's pose_symmetric. Off for the random-weight model: its head gives nearly the same
    # 6-vector both ways, so the two-way form (their half difference) is a cancellation whose
    # relative error measures the subtraction, not the precision; off, the budgets read the
    # network's own pose, as for the paper.
    pose_symmetric: bool = True


# The trained model's pose reads the difference of the two frames' encoder tokens, which magnifies
# any rounding of what feeds it (docs/QUANTIZATION.md, "The bundled trained model"): its int8 file
# is made with --auto-precision on the sample frames (scripts/make_trained_model.sh), and in fp16
# the patch embedding and the encoder stay fp32.
TRAINED_INT8 = {"precision": "int8", "auto_precision": True, "calibrate": os.path.join(SAMPLE, "rgb")}
TRAINED_FP16 = {"precision": "fp16", "stage_precision": "patch_embed=fp32,encoder=fp32"}

MODELS: List[ModelCase] = [
    ModelCase("crocodvo-small-dpt-ad", random_zoo_checkpoint, BUNDLED_RANDOM, pose_symmetric=False),
    ModelCase("crocodvo-small-trained", TRAINED_CHECKPOINT, TRAINED_DVO, TRAINED_INT8, TRAINED_FP16,
              ("--auto-precision",)),
]

RUN_FAMILIES = ("auto", "reference")


def sample_frames() -> List[np.ndarray]:
    from crocodvo import pngio
    rows = [l.split() for l in open(os.path.join(SAMPLE, "rgb.txt")) if l.strip() and not l.startswith("#")]
    frames = []
    for _, name in rows:
        img = np.asarray(pngio.read_png(os.path.join(SAMPLE, name)))
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] >= 3, (name, img.shape, img.dtype)
        frames.append(np.ascontiguousarray(img[:, :, :3]))
    return frames


def run_stream(lib, path: str, family: str, frames, symmetric: bool = True) -> Dict[str, object]:
    """symmetric: the session's pose_symmetric (default on; off: the paper's head alone)."""
    with dvo_ctypes.Model(lib, path, None if family == "auto" else family) as m, \
            dvo_ctypes.Session(m, 2, pose_symmetric=symmetric) as s:
        results = [s.push(f) for f in frames]
        info = {"kernels": m.info.kernels.decode(), "width": m.info.width, "height": m.info.height,
                "min_depth": m.info.min_depth, "max_depth": m.info.max_depth,
                "packed_at_load": m.info.layers_packed_at_load}
    return {"info": info, "results": results}


def _load_dvo_outputs():
    """tools/dvo_outputs.py (loaded from its file: tools/ is not a package). Its angle metrics are
    the ones used here, so the cross-build comparison and these budgets measure the same thing."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("dvo_outputs", os.path.join(ROOT, "tools", "dvo_outputs.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_DVO_OUTPUTS = _load_dvo_outputs()
rotation_angle_deg = _DVO_OUTPUTS.rotation_angle_deg
vector_angle_deg = _DVO_OUTPUTS.vector_angle_deg


def rodrigues(r: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(r))
    K = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]], dtype=np.float64)
    if th == 0:
        return np.eye(3)
    return np.eye(3) + math.sin(th) / th * K + (1 - math.cos(th)) / th ** 2 * (K @ K)


def differences(q, ref) -> Dict[str, np.ndarray]:
    """Per frame (depth) and per frame pair (pose, frames 1..) differences of stream q against ref."""
    d = {"absrel": [], "depth_rel_l2": [], "rotation_deg": [], "translation_dir_deg": [], "pose6_rel_l2": []}
    for t, (a, b) in enumerate(zip(q, ref)):
        da, db = a.depth.astype(np.float64), b.depth.astype(np.float64)
        d["absrel"].append(float(np.mean(np.abs(da - db) / db)))
        d["depth_rel_l2"].append(float(np.linalg.norm(da - db) / np.linalg.norm(db)))
        if t == 0:
            continue
        d["rotation_deg"].append(rotation_angle_deg(a.pose[:3, :3].T @ b.pose[:3, :3]))
        d["translation_dir_deg"].append(vector_angle_deg(a.pose[:3, 3], b.pose[:3, 3]))
        d["pose6_rel_l2"].append(float(np.linalg.norm(a.pose6 - b.pose6) / np.linalg.norm(b.pose6)))
    return {k: np.asarray(v) for k, v in d.items()}


def describe(tag: str, d: Dict[str, np.ndarray]) -> str:
    return (f"{tag}: depth AbsRel max {d['absrel'].max():.3g} (frame {int(d['absrel'].argmax())}) mean "
            f"{d['absrel'].mean():.3g}, depth rel L2 max {d['depth_rel_l2'].max():.3g}; rotation max "
            f"{d['rotation_deg'].max():.3g} deg, translation direction max {d['translation_dir_deg'].max():.3g} deg, "
            f"pose6 rel L2 max {d['pose6_rel_l2'].max():.3g}")


def measure(checkpoint: str, folder: str, families=RUN_FAMILIES, frames=None,
            int8_options: Optional[Dict[str, object]] = None,
            fp16_options: Optional[Dict[str, object]] = None, symmetric: bool = True) -> Dict[str, object]:
    """Converts the checkpoint to fp32 / fp16 / int8 in `folder` and runs each on every family.
    int8_options / fp16_options replace those files' convert() options (default: the precision);
    symmetric: the sessions' pose_symmetric."""
    from dvo_convert import convert
    frames = sample_frames() if frames is None else frames
    lib = dvo_ctypes.load()
    paths = {}
    chosen = {"fp32": None, "fp16": fp16_options, "int8": int8_options}
    for prec in ("fp32", "fp16", "int8"):
        paths[prec] = os.path.join(folder, f"{prec}.dvo")
        convert(checkpoint, paths[prec], **dict(chosen[prec] or {"precision": prec}))
    runs = {(prec, fam): run_stream(lib, paths[prec], fam, frames, symmetric) for prec in paths for fam in families}
    return {"checkpoint": checkpoint, "paths": paths, "runs": runs, "frames": frames, "lib": lib,
            "symmetric": symmetric}


@pytest.fixture(scope="module", params=MODELS, ids=[m.name for m in MODELS])
def model(request, tmp_path_factory):
    from conftest import require_file
    require_file(dvo_ctypes.LIBRARY, "the shared runtime library")
    case: ModelCase = request.param
    folder = str(tmp_path_factory.mktemp(case.name))
    if callable(case.checkpoint):
        ckpt = case.checkpoint(folder)
    else:
        require_file(case.checkpoint, f"the checkpoint of {case.name}")
        ckpt = case.checkpoint
    m = measure(ckpt, folder, int8_options=case.int8_options, fp16_options=case.fp16_options,
                symmetric=case.pose_symmetric)
    m["case"] = case
    m["folder"] = folder
    return m


@pytest.mark.parametrize("case", [m for m in MODELS if m.bundled], ids=lambda m: m.name)
def test_fp32_conversion_is_the_bundled_model(case, tmp_path):
    """The budget is measured on the bundled model itself: its checkpoint converts to it."""
    from conftest import require_file
    from dvo_convert import convert
    require_file(case.bundled, f"the bundled {case.name}")
    ckpt = case.checkpoint(str(tmp_path)) if callable(case.checkpoint) else case.checkpoint
    require_file(ckpt, f"the checkpoint of {case.name}")
    convert(ckpt, str(tmp_path / "fp32.dvo"))
    with open(tmp_path / "fp32.dvo", "rb") as a, open(case.bundled, "rb") as b:
        assert a.read() == b.read(), f"{ckpt} does not convert to {case.bundled}"


def test_files_hold_the_precisions(model):
    # What the budget compares must really be quantised: int8 tensors in the int8 file, fp16 in
    # the fp16 file, none in the fp32 file.
    counts = {}
    for prec, path in model["paths"].items():
        table = dvo_format.read_dvo(path).meta["table"]
        counts[prec] = {dt: sum(t["dtype"] == dt for t in table) for dt in ("F32", "F16", "I8")}
    assert counts["fp32"]["F16"] == counts["fp32"]["I8"] == 0
    assert counts["fp16"]["I8"] == 0 and counts["fp16"]["F16"] > 0
    assert counts["int8"]["I8"] > 0


@pytest.mark.parametrize("family", RUN_FAMILIES)
def test_runtime_results_are_consistent(model, family):
    """The binding reads dvo_frame_result right: sizes, first-frame identity, frame indices,
    self-check off, pose6 the axis-angle of the 4x4 pose, depth inside the model's range."""
    for prec in ("fp32", "fp16", "int8"):
        run = model["runs"][(prec, family)]
        info, res = run["info"], run["results"]
        assert len(res) == len(model["frames"]) == 24
        if family != "auto":
            assert info["kernels"] == family
        for t, r in enumerate(res):
            assert r.depth.shape == (info["height"], info["width"])
            assert np.all(np.isfinite(r.depth))
            assert r.depth.min() >= info["min_depth"] and r.depth.max() <= info["max_depth"]
            assert r.frame_index == t and r.is_first_frame == (t == 0)
            assert r.quality == -1.0
            np.testing.assert_allclose(rodrigues(r.pose6[:3]), r.pose[:3, :3], rtol=0, atol=1e-5)
            np.testing.assert_array_equal(r.pose6[3:], r.pose[:3, 3])
            np.testing.assert_array_equal(r.pose[3], [0, 0, 0, 1])
            if t == 0:
                np.testing.assert_array_equal(r.pose, np.eye(4))
            else:
                assert np.linalg.norm(r.pose6) > 0
        # The frames move: consecutive depth maps differ.
        assert all(np.abs(a.depth - b.depth).max() > 0 for a, b in zip(res, res[1:]))


@pytest.mark.parametrize("family", RUN_FAMILIES)
def test_int8_within_budget(model, family):
    ref = model["runs"][("fp32", family)]["results"]
    d = differences(model["runs"][("int8", family)]["results"], ref)
    tag = f"int8 vs fp32, {model['case'].name}, {model['runs'][('int8', family)]['info']['kernels']}"
    print("\n" + describe(tag, d))
    assert d["absrel"].max() > 0   # the int8 model computes something else than the fp32 one
    bad = np.flatnonzero(d["absrel"] > INT8_DEPTH_ABSREL)
    assert bad.size == 0, f"{tag}: depth AbsRel over {INT8_DEPTH_ABSREL} at frames {bad.tolist()}: {d['absrel'][bad]}"
    bad = np.flatnonzero(d["rotation_deg"] > INT8_ROTATION_DEG)
    assert bad.size == 0, f"{tag}: rotation over {INT8_ROTATION_DEG} deg at pairs {(bad + 1).tolist()}"
    bad = np.flatnonzero(d["translation_dir_deg"] > INT8_TRANSLATION_DIR_DEG)
    assert bad.size == 0, (f"{tag}: translation direction over {INT8_TRANSLATION_DIR_DEG} deg at pairs "
                           f"{(bad + 1).tolist()}: {d['translation_dir_deg'][bad]}")


# The DPT head in int8 too (its 3x3 convolutions: per-channel weights, the input map quantised per
# tensor at run time): the trained model's recipe with --stage-precision dpt=int8 --int8-convs int8.
TRAINED_INT8_DPT = dict(TRAINED_INT8, stage_precision="dpt=int8", int8_convs="int8")


@pytest.fixture(scope="module")
def trained_int8_dpt(tmp_path_factory):
    from conftest import require_file
    from dvo_convert import convert
    require_file(dvo_ctypes.LIBRARY, "the shared runtime library")
    folder = str(tmp_path_factory.mktemp("int8_dpt"))
    paths = {"fp32": os.path.join(folder, "fp32.dvo"), "int8": os.path.join(folder, "int8_dpt.dvo")}
    convert(TRAINED_CHECKPOINT, paths["fp32"])
    convert(TRAINED_CHECKPOINT, paths["int8"], **TRAINED_INT8_DPT)
    lib, frames = dvo_ctypes.load(), sample_frames()
    return {"paths": paths, "runs": {(p, f): run_stream(lib, paths[p], f, frames) for p in paths for f in RUN_FAMILIES}}


@pytest.mark.parametrize("family", RUN_FAMILIES)
def test_int8_dpt_convolutions_within_budget(trained_int8_dpt, family):
    f = dvo_format.read_dvo(trained_int8_dpt["paths"]["int8"])
    convs = [t for t in f.meta["table"] if t["name"].startswith("depth_head.scratch.") and t["name"].endswith("conv1.weight")]
    assert convs and all(t["dtype"] == "I8" for t in convs), "the residual units' convolutions are int8"
    runs = trained_int8_dpt["runs"]
    d = differences(runs[("int8", family)]["results"], runs[("fp32", family)]["results"])
    tag = f"int8 (DPT too) vs fp32, crocodvo-small-trained, {runs[('int8', family)]['info']['kernels']}"
    print("\n" + describe(tag, d))
    assert d["absrel"].max() > 0
    assert d["absrel"].max() <= INT8_DEPTH_ABSREL, tag
    assert d["rotation_deg"].max() <= INT8_ROTATION_DEG, tag
    assert d["translation_dir_deg"].max() <= INT8_TRANSLATION_DIR_DEG, tag


@pytest.mark.parametrize("family", RUN_FAMILIES)
def test_fp16_within_budget(model, family):
    ref = model["runs"][("fp32", family)]["results"]
    d = differences(model["runs"][("fp16", family)]["results"], ref)
    tag = f"fp16 vs fp32, {model['case'].name}, {model['runs'][('fp16', family)]['info']['kernels']}"
    print("\n" + describe(tag, d))
    assert d["absrel"].max() > 0
    bad = np.flatnonzero(d["absrel"] > FP16_DEPTH_ABSREL)
    assert bad.size == 0, f"{tag}: depth AbsRel over {FP16_DEPTH_ABSREL} at frames {bad.tolist()}: {d['absrel'][bad]}"
    bad = np.flatnonzero(d["pose6_rel_l2"] > FP16_POSE6_REL_L2)
    assert bad.size == 0, f"{tag}: pose6 relative L2 over {FP16_POSE6_REL_L2} at pairs {(bad + 1).tolist()}"


def _runtime_family(model) -> str:
    fam = model["runs"][("int8", "auto")]["info"]["kernels"]
    if fam == "reference":
        pytest.fail("the runtime picks the reference family on this machine: nothing to pre-pack for")
    return fam


@pytest.mark.parametrize("precision", ["fp32", "fp16", "int8"])
def test_prepacked_model_repacks_nothing_and_equals_packed_at_load(model, precision):
    """--pack FAMILY stores every layer weight in the runtime's layout: the runtime uses them all
    in place (nothing packed at open) and computes the same bits as from the plain file."""
    from dvo_convert import convert
    auto = model["runs"][(precision, "auto")]
    fam = _runtime_family(model)
    chosen = {"fp16": model["case"].fp16_options, "int8": model["case"].int8_options}.get(precision)
    path = os.path.join(model["folder"], f"{precision}-{fam}.dvo")
    convert(model["checkpoint"], path, **dict(chosen or {"precision": precision}, pack=fam))
    assert auto["info"]["packed_at_load"] > 0
    run = run_stream(model["lib"], path, fam, model["frames"], model["symmetric"])
    assert run["info"]["packed_at_load"] == 0
    for a, b in zip(run["results"], auto["results"]):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.pose6, b.pose6)


# int8 with the DPT head's convolutions int8 too.
INT8_ALL = {"precision": "int8", "stage_precision": "dpt=int8", "int8_convs": "int8"}


def test_model_packed_for_another_family_is_repacked_at_load(model):
    """A file packed for any other family opens everywhere: its layers are unpacked and packed for
    the family that runs, and give the bits of the plain file."""
    from dvo_convert import convert
    fam = _runtime_family(model)
    plain = os.path.join(model["folder"], "int8-all.dvo")
    convert(model["checkpoint"], plain, **INT8_ALL)
    want = {f: run_stream(model["lib"], plain, f, model["frames"][:3], model["symmetric"]) for f in (fam, "reference")}
    # dvo_convert --inspect marks exactly the layers the runtime repacks here.
    assert f"by default: {want[fam]['info']['packed_at_load']} of " in dvo_format.describe(plain, tensors=False)
    for other in (f for f in SIMD_FAMILIES if f != fam):
        path = os.path.join(model["folder"], f"int8-all-{other}.dvo")
        convert(model["checkpoint"], path, **dict(INT8_ALL, pack=other))
        table = dvo_format.read_dvo(path).meta["table"]
        convs = [t for t in table if t["dtype"] == "I8" and dvo_packing.layer_kind(t["name"], t["shape"]) == "conv"]
        assert convs and all(t["packing"] == other for t in convs)
        for f in (fam, "reference"):
            run = run_stream(model["lib"], path, f, model["frames"][:3], model["symmetric"])
            if f == fam:
                assert f"by default: {run['info']['packed_at_load']} of " in dvo_format.describe(path, tensors=False)
            packed_here = want[f]["info"]["packed_at_load"]
            assert run["info"]["packed_at_load"] == (packed_here if f == fam else
                                                      sum(t["packing"] != "reference" for t in table)), (other, f)
            for a, b in zip(run["results"], want[f]["results"]):
                np.testing.assert_array_equal(a.depth, b.depth)
                np.testing.assert_array_equal(a.pose6, b.pose6)


def test_packed_scales_that_differ_from_the_quantisation_table_are_refused(model):
    """The kernels of a pre-packed int8 layer read the scales stored beside its weights: the
    runtime checks them against the file's (verified) quantisation table."""
    from dvo_convert import convert
    fam = _runtime_family(model)
    path = os.path.join(model["folder"], f"int8-{fam}-bad-scale.dvo")
    convert(model["checkpoint"], path, precision="int8", pack=fam)
    f = dvo_format.read_dvo(path)
    t = f.entry("enc_blocks.0.mlp.fc1.weight")
    # The scales are the layout's last side table: the packed bytes end with them and their padding.
    packed = bytearray(f.tensors[t["name"]].tobytes())
    n = t["shape"][0]
    start = len(packed) - _a64(((n + 15) // 16) * 16 * 4)
    assert np.array_equal(np.frombuffer(bytes(packed[start:start + 4 * n]), "<f4"), t["quant"]["scale"])
    packed[start:start + 4] = np.float32(t["quant"]["scale"][0] * 2).tobytes()
    raw = bytearray(open(path, "rb").read())
    at = f.preamble["data_offset"] + t["data_offset"]
    raw[at:at + len(packed)] = packed
    with open(path, "wb") as out:
        out.write(raw)
    with pytest.raises(dvo_ctypes.DvoError) as e:
        dvo_ctypes.Model(model["lib"], path, fam)
    assert e.value.status == 3 and "packed scales differ" in str(e.value), str(e.value)   # DVO_ERROR_INVALID_MODEL


# ---- c. the calibration CLI and static activations ---------------------------------------------

REPORT_LAYER_KEYS = {"name", "stage", "kind", "precision", "input_scale", "input_absmax", "clip_fraction", "rel_error"}
END_TO_END_KEYS = {"frames", "depth_absrel_mean", "depth_absrel_max", "rotation_deg_max", "rotation_deg_mean",
                   "translation_dir_deg_max", "translation_dir_deg_mean"}


def test_calibrate_report_and_static_activations(model):
    out = os.path.join(model["folder"], "int8-static.dvo")
    rep_path = os.path.join(model["folder"], "report.json")
    r = subprocess.run([CLI, model["checkpoint"], "-o", out, "--precision", "int8", "--calibrate",
                        os.path.join(SAMPLE, "rgb"), "--report", rep_path, *model["case"].static_args],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert "quantisation report (static activations" in r.stderr and "static activation scales" in r.stdout
    with open(rep_path) as f:
        rep = json.load(f)
    assert rep["activations"] == "static" and rep["percentile"] == 99.99 and rep["frames"] == 24
    assert set(rep["end_to_end"]) == END_TO_END_KEYS and rep["end_to_end"]["frames"] == 24

    # The report's layers are exactly the file's quantised weights, with the same precisions and,
    # for int8, the input scale the file carries.
    f = dvo_format.read_dvo(out)
    stored = {t["name"][:-len(".weight")]: t for t in f.meta["table"]
              if t["name"].endswith(".weight") and t["dtype"] in ("I8", "F16")}
    layers = {row["name"]: row for row in rep["layers"]}
    assert len(layers) == len(rep["layers"])
    assert set(layers) == set(stored)
    int8 = [n for n, t in stored.items() if t["dtype"] == "I8"]
    assert int8 and set(rep["input_scales"]) == set(int8)
    for name, row in layers.items():
        assert set(row) == REPORT_LAYER_KEYS, name
        t = stored[name]
        assert row["precision"] == ("int8" if t["dtype"] == "I8" else "fp16"), name
        assert math.isfinite(row["rel_error"]) and row["rel_error"] > 0, name
        if t["dtype"] == "I8":
            s = row["input_scale"]
            assert s > 0 and np.float32(s) == np.float32(t["quant"]["input_scale"]) == np.float32(rep["input_scales"][name])
            # The 99.99th percentile of |x| cannot exceed the maximum, and clips at most 0.01% of
            # the values (those above 127.5 * scale).
            assert s * 127 <= row["input_absmax"] * (1 + 1e-6), name
            assert 0 <= row["clip_fraction"] <= 1e-4, name
        else:
            assert row["input_scale"] == 0 and row["input_absmax"] is None and t["quant"] is None, name

    # The static file in the runtime, against the same fp32 runs as b.
    for family in RUN_FAMILIES:
        run = run_stream(model["lib"], out, family, model["frames"], model["symmetric"])
        d = differences(run["results"], model["runs"][("fp32", family)]["results"])
        tag = f"int8 static vs fp32, {model['case'].name}, {run['info']['kernels']}"
        print("\n" + describe(tag, d))
        assert d["absrel"].max() <= INT8_DEPTH_ABSREL, tag
        assert d["rotation_deg"].max() <= INT8_ROTATION_DEG, tag
        assert d["translation_dir_deg"].max() <= INT8_TRANSLATION_DIR_DEG, tag


# ---- measuring other checkpoints ---------------------------------------------------------------

def main(argv=None) -> int:
    """/usr/bin/python3 tests/python/test_quantize.py CKPT.pth [...] [--precision P]
    [--stage-precision S] [--layer-precision L]: the figures of b for any checkpoints (no
    assertions), e.g. before adding one to MODELS. The options change the quantised file (default
    --precision int8), e.g. --precision fp32 --stage-precision encoder=int8 for one stage alone."""
    import argparse
    import tempfile
    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--precision", default="int8")
    p.add_argument("--stage-precision")
    p.add_argument("--layer-precision")
    args = p.parse_args(argv)
    options = {"precision": args.precision, "stage_precision": args.stage_precision,
               "layer_precision": args.layer_precision}
    label = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in options.items() if v is not None)
    import torch
    torch.set_num_threads(2)
    frames = sample_frames()
    for ck in args.checkpoints:
        with tempfile.TemporaryDirectory() as tmp:
            m = measure(ck, tmp, frames=frames, int8_options=options)
            for fam in RUN_FAMILIES:
                ref = m["runs"][("fp32", fam)]["results"]
                for prec in ("int8", "fp16"):
                    run = m["runs"][(prec, fam)]
                    what = f"({label})" if prec == "int8" else "fp16"
                    print(describe(f"{os.path.basename(ck)} {what} vs fp32, {run['info']['kernels']}",
                                   differences(run["results"], ref)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
