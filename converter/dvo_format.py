"""The .dvo model file: writer and reader of the exact layout of docs/MODEL_FORMAT.md.

    [0, 64)                      little-endian preamble (magic, version, section offsets, crc32)
    [64, 64 + flatbuffer_size)   flatbuffer, root table dvo.fb.Model, file identifier "DVOM"
    zero padding
    [data_offset, file_size)     tensor bytes; data_offset and every tensor offset are multiples of 64

This module depends on numpy and the generated bindings under python/dvo/fb only (no torch),
so tools and tests can read a file without the PyTorch reference.  `python3 dvo_format.py FILE`
prints the preamble, the hyper-parameters and the tensor table.

Format 1.1 (docs/MODEL_FORMAT.md) adds fp16 (F16) and int8 (I8, symmetric per-output-channel
`quant`, optional static activation scale `quant.input_scale`) tensors and pre-packed Linear
weights (`packing`, layouts in dvo_packing.py). A file that uses none of them is written as 1.0,
byte for byte what format 1.0 wrote.
"""
from __future__ import annotations

import os
import struct
import sys
import zlib
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Mapping, Sequence, Tuple

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))
_PYTHON = os.path.join(os.path.dirname(_HERE), "python")  # the dvo package: its fb/ holds the bindings
for _p in (_HERE, _PYTHON):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import flatbuffers  # noqa: E402
from dvo.fb import DType as _DType  # noqa: E402
from dvo.fb import HyperParams as _HP  # noqa: E402
from dvo.fb import Model as _Model  # noqa: E402
from dvo.fb import Quantization as _Quant  # noqa: E402
from dvo.fb import Tensor as _Tensor  # noqa: E402

import dvo_packing  # noqa: E402

MAGIC = b"CROCODVO"
VERSION_MAJOR = 1
VERSION_MINOR = 1          # this reader/writer's version: reads every 1.x file
VERSION_MINOR_FP32 = 0     # what a plain fp32, unpacked file is written as (format 1.0 bytes)
PREAMBLE_SIZE = 64
ALIGN = 64
FILE_IDENTIFIER = b"DVOM"
DEFAULT_PRODUCER = "dvo_convert 0.1"

# magic, major, minor, preamble_size, fb_offset, fb_size, data_offset, data_size, file_size, flags
_PREAMBLE = struct.Struct("<8sHHIQQQQQI")
assert _PREAMBLE.size == 60

_DTYPES = {  # schema DType -> (name, numpy dtype, bytes per element)
    _DType.DType.F32: ("F32", np.dtype("<f4"), 4),
    _DType.DType.F16: ("F16", np.dtype("<f2"), 2),
    _DType.DType.I8: ("I8", np.dtype("i1"), 1),
    _DType.DType.U8: ("U8", np.dtype("u1"), 1),
    _DType.DType.I32: ("I32", np.dtype("<i4"), 4),
}
_DTYPE_BY_NAME = {v[0]: k for k, v in _DTYPES.items()}
# What this reader returns as arrays: fp32, fp16 (float16 arrays) and int8 with quantisation.
_READABLE_DTYPES = {_DType.DType.F32, _DType.DType.F16, _DType.DType.I8}

_POS_EMBED = {"cosine": 0, "RoPE": 1}
_DEPTH_HEAD = {"linear": 0, "dpt": 1}
_DEPTH_ACTIVATION = {"sigmoid_disparity": 0}

# HyperParams scalar fields in schema order: (field, kind); kind "i" int32, "f" float32.
_HP_SCALARS = (
    ("img_height", "i"), ("img_width", "i"), ("patch_size", "i"),
    ("enc_dim", "i"), ("enc_depth", "i"), ("enc_heads", "i"), ("enc_mlp_dim", "i"),
    ("dec_dim", "i"), ("dec_depth", "i"), ("dec_heads", "i"), ("dec_mlp_dim", "i"),
    ("norm_eps", "f"), ("rope_f0", "f"),
    ("dpt_feature_dim", "i"), ("dpt_last_dim", "i"),
    ("adapter_dim", "i"), ("adapter_scale", "f"),
    ("pose_hidden_dim", "i"), ("pose_rot_scale", "f"), ("pose_trans_scale", "f"),
    ("min_depth", "f"), ("max_depth", "f"),
)
_HP_VECTORS = (("dpt_hooks", "i"), ("dpt_layer_dims", "i"), ("mean", "f"), ("std", "f"))


def align_up(n: int, a: int = ALIGN) -> int:
    return (n + a - 1) // a * a


def _camel(field_name: str) -> str:
    return "".join(p[:1].upper() + p[1:] for p in field_name.split("_"))


def _f32_value(x: float) -> float:
    """The shortest decimal that round-trips through float32: 1e-6 comes back as 1e-06."""
    return float(str(np.float32(x)))


def format_rope(base: float) -> str:
    """pos_embed string of DVOConfig for a RoPE base: 100 -> "RoPE100"."""
    return "RoPE" + (str(int(base)) if float(base).is_integer() else repr(float(base)))


# ---- preamble ------------------------------------------------------------------------------

def pack_preamble(fb_size: int, data_offset: int, data_size: int, *,
                  version: Tuple[int, int] = (VERSION_MAJOR, VERSION_MINOR_FP32), flags: int = 0,
                  fb_offset: int = PREAMBLE_SIZE) -> bytes:
    head = _PREAMBLE.pack(MAGIC, version[0], version[1], PREAMBLE_SIZE, fb_offset, fb_size,
                          data_offset, data_size, data_offset + data_size, flags)
    return head + struct.pack("<I", zlib.crc32(head) & 0xFFFFFFFF)


def parse_preamble(raw: bytes) -> Dict[str, Any]:
    """Decodes the 64-byte preamble without validating it (see read_dvo for the checks)."""
    if len(raw) < PREAMBLE_SIZE:
        raise ValueError(f"not a .dvo file: {len(raw)} bytes, shorter than the {PREAMBLE_SIZE}-byte preamble")
    (magic, major, minor, psize, fb_off, fb_size, d_off, d_size, f_size, flags) = _PREAMBLE.unpack_from(raw, 0)
    (crc,) = struct.unpack_from("<I", raw, 60)
    return {"magic": magic, "version_major": major, "version_minor": minor, "preamble_size": psize,
            "flatbuffer_offset": fb_off, "flatbuffer_size": fb_size, "data_offset": d_off,
            "data_size": d_size, "file_size": f_size, "flags": flags, "preamble_crc32": crc}


# ---- hyper-parameters ----------------------------------------------------------------------

def hparams_from_config(cfg: Any) -> Dict[str, Any]:
    """The HyperParams of a DVOConfig (or a mapping with its field names), config-level values.

    Keys are the schema's HyperParams fields; pos_embed is "cosine" or "RoPE" (rope_base carries
    the base), depth_head "linear"/"dpt", depth_activation "sigmoid_disparity", vectors tuples.
    """
    get = (lambda k: cfg[k]) if isinstance(cfg, Mapping) else (lambda k: getattr(cfg, k))
    out: Dict[str, Any] = {}
    for k, kind in _HP_SCALARS:
        out[k] = int(get(k)) if kind == "i" else float(get(k))
    for k, kind in _HP_VECTORS:
        out[k] = tuple(int(v) if kind == "i" else float(v) for v in get(k))
    pe = str(get("pos_embed"))
    if pe == "cosine":
        out["pos_embed"], out["rope_base"] = "cosine", 0.0
    elif pe.startswith("RoPE"):
        try:
            out["pos_embed"], out["rope_base"] = "RoPE", float(pe[len("RoPE"):])
        except ValueError:
            raise ValueError(f"pos_embed {pe!r}: expected 'cosine' or 'RoPE<base>'") from None
    else:
        raise ValueError(f"pos_embed {pe!r}: expected 'cosine' or 'RoPE<base>'")
    out["depth_head"] = str(get("depth_head"))
    out["depth_activation"] = str(get("depth_activation"))
    if out["depth_head"] not in _DEPTH_HEAD:
        raise ValueError(f"depth_head {out['depth_head']!r} has no schema enum value")
    if out["depth_activation"] not in _DEPTH_ACTIVATION:
        raise ValueError(f"depth_activation {out['depth_activation']!r} has no schema enum value")
    return out


def config_dict_from_hparams(hp: Mapping[str, Any], name: str, variant: str) -> Dict[str, Any]:
    """The inverse of hparams_from_config: a dict for models.crocodvo.config.config_from_dict."""
    d = {k: v for k, v in hp.items() if k != "rope_base"}
    d["pos_embed"] = "cosine" if hp["pos_embed"] == "cosine" else format_rope(hp["rope_base"])
    d["name"], d["variant"] = name, variant
    return d


def _build_flatbuffer(hp: Mapping[str, Any], table: Sequence["_Entry"],
                      name: str, variant: str, producer: str, description: str) -> bytes:
    b = flatbuffers.Builder(4096)
    b.ForceDefaults(True)  # every scalar is present: a reader never depends on schema defaults
    t_offs = []
    for e in table:
        s_name = b.CreateString(e.name)
        s_shape = b.CreateNumpyVector(np.asarray(e.shape, dtype="<i8").reshape(-1))
        o_quant = None
        if e.scale is not None:
            v_scale = b.CreateNumpyVector(np.asarray(e.scale, dtype="<f4").reshape(-1))
            _Quant.Start(b)
            _Quant.AddScale(b, v_scale)
            _Quant.AddAxis(b, e.axis)
            _Quant.AddInputScale(b, e.input_scale)
            o_quant = _Quant.End(b)
        _Tensor.Start(b)
        _Tensor.AddName(b, s_name)
        _Tensor.AddShape(b, s_shape)
        _Tensor.AddDtype(b, _DTYPE_BY_NAME[e.dtype])
        _Tensor.AddDataOffset(b, e.offset)
        _Tensor.AddDataSize(b, e.size)
        if o_quant is not None:
            _Tensor.AddQuant(b, o_quant)
        if e.packing != "reference":  # format 1.1 field, absent (= Reference) otherwise
            _Tensor.AddPacking(b, dvo_packing.PACKING_ENUM[e.packing])
        t_offs.append(_Tensor.End(b))
    _Model.StartTensorsVector(b, len(t_offs))
    for o in reversed(t_offs):
        b.PrependUOffsetTRelative(o)
    v_tensors = b.EndVector()

    vecs = {k: b.CreateNumpyVector(np.asarray(hp[k], dtype="<i4" if kind == "i" else "<f4").reshape(-1))
            for k, kind in _HP_VECTORS}
    _HP.Start(b)
    for k, kind in _HP_SCALARS:
        getattr(_HP, "Add" + _camel(k))(b, hp[k])
    _HP.AddPosEmbed(b, _POS_EMBED[hp["pos_embed"]])
    _HP.AddRopeBase(b, hp["rope_base"])
    _HP.AddDepthHead(b, _DEPTH_HEAD[hp["depth_head"]])
    _HP.AddDepthActivation(b, _DEPTH_ACTIVATION[hp["depth_activation"]])
    for k, _ in _HP_VECTORS:
        getattr(_HP, "Add" + _camel(k))(b, vecs[k])
    o_hp = _HP.End(b)

    strs = [b.CreateString(s) for s in (name, variant, producer, description)]
    _Model.Start(b)
    _Model.AddName(b, strs[0])
    _Model.AddVariant(b, strs[1])
    _Model.AddProducer(b, strs[2])
    _Model.AddDescription(b, strs[3])
    _Model.AddHparams(b, o_hp)
    _Model.AddTensors(b, v_tensors)
    b.Finish(_Model.End(b), file_identifier=FILE_IDENTIFIER)
    return bytes(b.Output())


# ---- writer --------------------------------------------------------------------------------

@dataclass
class TensorData:
    """One tensor for write_dvo beyond plain float32 (format 1.1).

    data: the stored layout as float32 / float16 / int8, or, for a packed tensor, the packed bytes
    (uint8, dvo_packing.pack_tensor) with `shape` the logical stored shape and `dtype` "I8", "F16" or "F32".
    int8 tensors carry `scale` (one per index of `axis`, 0: per output channel) and optionally the
    static activation scale `input_scale` (0 = dynamic).
    """
    name: str
    data: np.ndarray
    shape: Tuple[int, ...] = None
    dtype: str = None
    packing: str = "reference"
    scale: np.ndarray = None
    axis: int = 0
    input_scale: float = 0.0


@dataclass
class _Entry:
    name: str
    shape: Tuple[int, ...]
    dtype: str
    offset: int
    size: int
    packing: str
    scale: Any
    axis: int
    input_scale: float


def _as_tensor_data(item) -> TensorData:
    if isinstance(item, TensorData):
        return item
    tname, arr = item
    return TensorData(str(tname), np.asarray(arr))


def _prepare(t: TensorData) -> Tuple[TensorData, bytes]:
    """Validates one tensor; returns it with shape/dtype filled in, and its bytes."""
    arr = np.asarray(t.data)
    np_to_dtype = {np.dtype(np.float32): "F32", np.dtype(np.float16): "F16", np.dtype(np.int8): "I8"}
    if t.packing != "reference":
        if t.packing not in dvo_packing.FAMILIES:
            raise ValueError(f"tensor {t.name!r}: unknown packing {t.packing!r}")
        if t.dtype not in dvo_packing.PACKED_DTYPES or t.shape is None or arr.dtype != np.uint8:
            raise ValueError(f"tensor {t.name!r}: a packed tensor needs uint8 bytes, its logical shape and dtype "
                             f"I8/F16/F32")
        shape = tuple(int(v) for v in t.shape)
        want = dvo_packing.tensor_packed_bytes(t.packing, t.dtype, t.name, shape)
        if arr.size != want:
            raise ValueError(f"tensor {t.name!r}: {arr.size} packed bytes, {t.packing} {t.dtype} {list(shape)} needs {want}")
        dtype, raw = t.dtype, np.ascontiguousarray(arr).tobytes()
    else:
        if arr.dtype not in np_to_dtype:
            raise ValueError(f"tensor {t.name!r}: dtype {arr.dtype}; format {VERSION_MAJOR}.{VERSION_MINOR} writes "
                             f"float32, float16 and int8")
        dtype = np_to_dtype[arr.dtype]
        if t.dtype is not None and t.dtype != dtype:
            raise ValueError(f"tensor {t.name!r}: dtype {t.dtype} given for a {arr.dtype} array")
        shape = tuple(int(v) for v in arr.shape)
        if t.shape is not None and tuple(t.shape) != shape:
            raise ValueError(f"tensor {t.name!r}: shape {tuple(t.shape)} given for an array of shape {shape}")
        raw = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<")).tobytes()
    if dtype == "I8":
        if t.scale is None:
            raise ValueError(f"tensor {t.name!r}: int8 needs per-channel scales")
        scale = np.asarray(t.scale, dtype=np.float32).reshape(-1)
        if not (0 <= t.axis < len(shape)) or scale.size != shape[t.axis]:
            raise ValueError(f"tensor {t.name!r}: {scale.size} scales for axis {t.axis} of {list(shape)}")
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError(f"tensor {t.name!r}: int8 scales must be finite and > 0")
        if not (np.isfinite(t.input_scale) and t.input_scale >= 0):
            raise ValueError(f"tensor {t.name!r}: input_scale {t.input_scale} must be finite and >= 0")
    elif t.scale is not None:
        raise ValueError(f"tensor {t.name!r}: only int8 tensors carry quantisation scales")
    if dtype == "F16" and t.packing == "reference" and not np.all(np.isfinite(arr)):
        raise ValueError(f"tensor {t.name!r}: fp16 values must be finite (a weight beyond +-65504?)")
    out = TensorData(t.name, arr, shape, dtype, t.packing,
                     None if t.scale is None else np.asarray(t.scale, dtype=np.float32).reshape(-1),
                     int(t.axis), float(np.float32(t.input_scale)))
    return out, raw


def write_dvo(path: str, cfg: Any, tensors: Iterable[Any], name: str = None,
              variant: str = None, producer: str = DEFAULT_PRODUCER, description: str = "") -> Dict[str, int]:
    """Writes a .dvo file; returns {"tensors", "file_size", "data_size", "flatbuffer_size", "version_minor"}.

    cfg: a DVOConfig or a mapping with its field names.  tensors: (state-dict name, float32
    array already in the stored layout) pairs, or TensorData for fp16 / int8 / packed tensors,
    written in the given order.  name/variant default to cfg's.  The version is 1.0 when every
    tensor is plain float32 (the exact bytes format 1.0 wrote), else 1.1.  The output is a pure
    function of the arguments (no timestamps), so conversion is reproducible byte for byte.  The
    file is written to PATH.tmp and renamed into place.
    """
    get = (lambda k: cfg[k]) if isinstance(cfg, Mapping) else (lambda k: getattr(cfg, k))
    name = get("name") if name is None else name
    variant = get("variant") if variant is None else variant
    hp = hparams_from_config(cfg)

    prepared: List[Tuple[TensorData, bytes]] = []
    seen = set()
    for item in tensors:
        t = _as_tensor_data(item)
        if t.name in seen:
            raise ValueError(f"tensor {t.name!r} given twice")
        seen.add(t.name)
        prepared.append(_prepare(t))

    table: List[_Entry] = []
    off = 0
    for t, raw in prepared:
        off = align_up(off)
        table.append(_Entry(t.name, t.shape, t.dtype, off, len(raw), t.packing, t.scale, t.axis, t.input_scale))
        off += len(raw)
    data_size = off
    plain = all(e.dtype == "F32" and e.packing == "reference" and e.scale is None for e in table)
    minor = VERSION_MINOR_FP32 if plain else VERSION_MINOR

    fb = _build_flatbuffer(hp, table, str(name), str(variant), str(producer), str(description))
    data_offset = align_up(PREAMBLE_SIZE + len(fb))
    pre = pack_preamble(len(fb), data_offset, data_size, version=(VERSION_MAJOR, minor))

    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(pre)
        f.write(fb)
        f.write(b"\0" * (data_offset - PREAMBLE_SIZE - len(fb)))
        pos = 0
        for (_, raw), e in zip(prepared, table):
            f.write(b"\0" * (e.offset - pos))
            f.write(raw)
            pos = e.offset + len(raw)
    os.replace(tmp, path)
    return {"tensors": len(table), "file_size": data_offset + data_size, "data_size": data_size,
            "flatbuffer_size": len(fb), "version_minor": minor}


# ---- reader --------------------------------------------------------------------------------

@dataclass
class DvoFile:
    preamble: Dict[str, Any]
    hparams: Dict[str, Any]                 # config-level values, see hparams_from_config
    # name -> array in the stored layout, file order: float32 (F32), float16 (F16), int8 (I8);
    # a pre-packed tensor (table "packing" != "reference") is its raw packed bytes (uint8, 1-D).
    tensors: Dict[str, np.ndarray]
    meta: Dict[str, Any] = field(default_factory=dict)  # name, variant, producer, description, table

    def config_dict(self) -> Dict[str, Any]:
        """A dict for models.crocodvo.config.config_from_dict (the DVOConfig the file describes)."""
        return config_dict_from_hparams(self.hparams, self.meta["name"], self.meta["variant"])

    def entry(self, name: str) -> Dict[str, Any]:
        """The tensor table row of `name` (name, shape, dtype, packing, quant, offsets)."""
        for t in self.meta["table"]:
            if t["name"] == name:
                return t
        raise KeyError(name)

    def float_tensor(self, name: str) -> np.ndarray:
        """The tensor as float32 in its stored layout: fp16 widened, int8 dequantised
        (q * scale along the quantisation axis), packed tensors unpacked first."""
        t = self.entry(name)
        a = self.tensors[name]
        if t["packing"] != "reference":
            a, _ = dvo_packing.unpack_tensor(t["packing"], t["dtype"], name, t["shape"], a)
        if t["dtype"] == "I8":
            q = t["quant"]
            shape = [1] * a.ndim
            shape[q["axis"]] = -1
            return (a.astype(np.float32) * q["scale"].reshape(shape)).astype(np.float32)
        return np.asarray(a, dtype=np.float32)


def _check(cond: bool, what: str, path: str) -> None:
    if not cond:
        raise ValueError(f"{path}: {what}")


def _read_hparams(hp) -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for k, kind in _HP_SCALARS:
        v = getattr(hp, _camel(k))()
        out[k] = int(v) if kind == "i" else _f32_value(v)
    for k, kind in _HP_VECTORS:
        n = getattr(hp, _camel(k) + "Length")()
        get = getattr(hp, _camel(k))
        out[k] = tuple(int(get(j)) if kind == "i" else _f32_value(get(j)) for j in range(n))
    pe, dh, da = hp.PosEmbed(), hp.DepthHead(), hp.DepthActivation()
    inv = {v: k for k, v in _POS_EMBED.items()}
    if pe not in inv:
        raise ValueError(f"unknown pos_embed enum value {pe}")
    out["pos_embed"] = inv[pe]
    out["rope_base"] = _f32_value(hp.RopeBase())
    inv = {v: k for k, v in _DEPTH_HEAD.items()}
    if dh not in inv:
        raise ValueError(f"unknown depth_head enum value {dh}")
    out["depth_head"] = inv[dh]
    inv = {v: k for k, v in _DEPTH_ACTIVATION.items()}
    if da not in inv:
        raise ValueError(f"unknown depth_activation enum value {da}")
    out["depth_activation"] = inv[da]
    return out


def read_dvo(path: str) -> DvoFile:
    """Reads and validates a .dvo file; raises ValueError naming the first problem.

    Checks: magic, version (a newer major is refused, naming both versions), preamble crc32,
    section bounds against the real file length (a truncated file is refused), the flatbuffer's
    file identifier, and for every tensor: dtype, 64-byte alignment, size = prod(shape) * itemsize,
    bounds inside the data section, no overlap, unique names.
    """
    with open(path, "rb") as f:
        raw = f.read()
    p = parse_preamble(raw)
    _check(p["magic"] == MAGIC, f"not a .dvo file (magic {p['magic']!r}, expected {MAGIC!r})", path)
    _check(p["version_major"] <= VERSION_MAJOR,
           f"file format version {p['version_major']}.{p['version_minor']} is newer than this reader's "
           f"{VERSION_MAJOR}.{VERSION_MINOR}; convert the model again or use a newer runtime", path)
    _check(p["version_major"] == VERSION_MAJOR,
           f"file format version {p['version_major']}.{p['version_minor']} is not supported "
           f"(this reader reads {VERSION_MAJOR}.x)", path)
    crc = zlib.crc32(raw[:60]) & 0xFFFFFFFF
    _check(crc == p["preamble_crc32"],
           f"preamble crc32 mismatch (stored {p['preamble_crc32']:#010x}, computed {crc:#010x}): corrupt file", path)
    _check(p["preamble_size"] >= PREAMBLE_SIZE, f"preamble_size {p['preamble_size']} < {PREAMBLE_SIZE}", path)
    _check(len(raw) >= p["file_size"],
           f"truncated: file is {len(raw)} bytes, its preamble says {p['file_size']}", path)
    _check(len(raw) == p["file_size"],
           f"file is {len(raw)} bytes, its preamble says {p['file_size']} (trailing bytes)", path)
    fb_off, fb_size = p["flatbuffer_offset"], p["flatbuffer_size"]
    d_off, d_size = p["data_offset"], p["data_size"]
    _check(d_off % ALIGN == 0, f"data_offset {d_off} is not a multiple of {ALIGN}", path)
    _check(fb_off >= p["preamble_size"] and fb_off % 8 == 0, f"bad flatbuffer_offset {fb_off}", path)
    _check(fb_size >= 8 and fb_off + fb_size <= d_off,
           f"flatbuffer [{fb_off}, {fb_off + fb_size}) overlaps the data section at {d_off}", path)
    _check(d_off + d_size == p["file_size"],
           f"data section [{d_off}, {d_off + d_size}) does not end at file_size {p['file_size']}", path)

    buf = raw[fb_off:fb_off + fb_size]
    _check(buf[4:8] == FILE_IDENTIFIER,
           f"flatbuffer file identifier {bytes(buf[4:8])!r}, expected {FILE_IDENTIFIER!r}", path)
    try:
        m = _Model.Model.GetRootAs(buf, 0)
        hp_t = m.Hparams()
        _check(hp_t is not None, "Model.hparams is missing", path)
        _check(not m.TensorsIsNone(), "Model.tensors is missing", path)
        hparams = _read_hparams(hp_t)
        dec = lambda s: s.decode("utf-8") if s is not None else ""  # noqa: E731
        meta: Dict[str, Any] = {"name": dec(m.Name()), "variant": dec(m.Variant()),
                                "producer": dec(m.Producer()), "description": dec(m.Description())}
        table = []
        for i in range(m.TensorsLength()):
            t = m.Tensors(i)
            tname = t.Name()
            _check(tname is not None, f"tensor #{i} has no name", path)
            shape = tuple(int(t.Shape(j)) for j in range(t.ShapeLength()))
            q = t.Quant()
            quant = None
            if q is not None:
                quant = {"scale": np.array([q.Scale(j) for j in range(q.ScaleLength())], dtype=np.float32),
                         "zero_point": (None if q.ZeroPointIsNone() else
                                        np.array([q.ZeroPoint(j) for j in range(q.ZeroPointLength())], dtype=np.int64)),
                         "axis": int(q.Axis()), "input_scale": float(np.float32(q.InputScale()))}
            pk = int(t.Packing())
            table.append({"name": tname.decode("utf-8"), "shape": shape, "dtype": t.Dtype(),
                          "data_offset": int(t.DataOffset()), "data_size": int(t.DataSize()),
                          "quantized": q is not None, "quant": quant,
                          "packing": dvo_packing.FAMILIES[pk] if 0 <= pk < len(dvo_packing.FAMILIES) else pk})
    except ValueError:
        raise
    except Exception as e:  # a corrupt flatbuffer surfaces as struct/index errors
        raise ValueError(f"{path}: corrupt flatbuffer ({type(e).__name__}: {e})") from None

    tensors: Dict[str, np.ndarray] = {}
    spans = []
    for i, t in enumerate(table):
        tn = t["name"]
        _check(tn not in tensors, f"tensor {tn!r} appears twice", path)
        _check(t["dtype"] in _DTYPES, f"tensor {tn!r}: unknown dtype {t['dtype']}", path)
        dname, npdt, isz = _DTYPES[t["dtype"]]
        code = t["dtype"]
        t["dtype"] = dname
        _check(code in _READABLE_DTYPES, f"tensor {tn!r}: dtype {dname} is not supported by this reader "
               f"(F32, F16, I8)", path)
        _check(isinstance(t["packing"], str), f"tensor {tn!r}: unknown packing enum value {t['packing']}", path)
        _check(all(s >= 0 for s in t["shape"]), f"tensor {tn!r}: negative dimension in {t['shape']}", path)
        n = int(np.prod(t["shape"], dtype=np.int64))
        if dname == "I8":
            q = t["quant"]
            _check(q is not None, f"tensor {tn!r}: int8 without quantisation parameters", path)
            _check(0 <= q["axis"] < len(t["shape"]) and q["scale"].size == t["shape"][q["axis"]],
                   f"tensor {tn!r}: {q['scale'].size} quantisation scales for axis {q['axis']} of {list(t['shape'])}",
                   path)
            _check(bool(np.all(np.isfinite(q["scale"])) and np.all(q["scale"] > 0)),
                   f"tensor {tn!r}: quantisation scales must be finite and > 0", path)
            _check(q["zero_point"] is None or not np.any(q["zero_point"]),
                   f"tensor {tn!r}: asymmetric int8 (non-zero zero points) is not supported", path)
            _check(np.isfinite(q["input_scale"]) and q["input_scale"] >= 0,
                   f"tensor {tn!r}: input_scale {q['input_scale']} must be finite and >= 0", path)
        else:
            _check(not t["quantized"], f"tensor {tn!r}: dtype {dname} carries quantisation parameters", path)
        if t["packing"] != "reference":
            _check(dname in dvo_packing.PACKED_DTYPES and len(t["shape"]) >= 2,
                   f"tensor {tn!r}: {dname} {list(t['shape'])} cannot be packed for {t['packing']}", path)
            want = dvo_packing.tensor_packed_bytes(t["packing"], dname, tn, t["shape"])
            _check(t["data_size"] == want, f"tensor {tn!r}: data_size {t['data_size']} != the {t['packing']} "
                   f"{dname} layout's {want} bytes", path)
        else:
            _check(t["data_size"] == n * isz,
                   f"tensor {tn!r}: data_size {t['data_size']} != prod{list(t['shape'])} * {isz}", path)
        _check(t["data_offset"] % ALIGN == 0, f"tensor {tn!r}: data_offset {t['data_offset']} "
               f"is not a multiple of {ALIGN}", path)
        _check(t["data_offset"] + t["data_size"] <= d_size,
               f"tensor {tn!r}: bytes [{t['data_offset']}, {t['data_offset'] + t['data_size']}) "
               f"lie outside the data section ({d_size} bytes)", path)
        spans.append((t["data_offset"], t["data_offset"] + t["data_size"], tn))
        if t["packing"] != "reference":
            tensors[tn] = np.frombuffer(raw, dtype=np.uint8, count=t["data_size"], offset=d_off + t["data_offset"])
        else:
            tensors[tn] = np.frombuffer(raw, dtype=npdt, count=n, offset=d_off + t["data_offset"]).reshape(t["shape"])
    spans.sort()
    for (a0, a1, an), (b0, b1, bn) in zip(spans, spans[1:]):
        _check(a1 <= b0 or a0 == a1 or b0 == b1, f"tensors {an!r} and {bn!r} overlap", path)
    meta["table"] = table
    return DvoFile(preamble=p, hparams=hparams, tensors=tensors, meta=meta)


# ---- inspection ----------------------------------------------------------------------------

def describe(path: str, tensors: bool = True) -> str:
    """Human-readable summary: preamble, model strings, hyper-parameters and the tensor table."""
    d = read_dvo(path)
    p = d.preamble
    lines = [f"{path}: .dvo format {p['version_major']}.{p['version_minor']}, {p['file_size']} bytes "
             f"(flatbuffer {p['flatbuffer_size']} B at {p['flatbuffer_offset']}, data {p['data_size']} B "
             f"at {p['data_offset']}), crc32 {p['preamble_crc32']:#010x}"]
    for k in ("name", "variant", "producer", "description"):
        lines.append(f"  {k:12s} {d.meta[k]}")
    lines.append("hparams:")
    for k, v in d.hparams.items():
        lines.append(f"  {k:18s} {v}")
    n_params = sum(int(np.prod(t["shape"], dtype=np.int64)) for t in d.meta["table"])
    counts = {}
    for t in d.meta["table"]:
        counts[t["dtype"]] = counts.get(t["dtype"], 0) + 1
    lines.append(f"tensors: {len(d.tensors)}, {n_params} parameters ("
                 + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) + ")")
    here = None
    try:
        here = dvo_packing.family_here()
    except dvo_packing.PackingLibraryMissing:
        lines.append("packing: (build/converter/libdvo_pack.so missing: what this machine repacks is not shown)")
    if here is not None:
        marked = [t["name"] for t in d.meta["table"]
                  if dvo_packing.repacked_at_open(t["name"], t["shape"], t["dtype"], t["packing"], here)]
        layers = sum(dvo_packing.layer_kind(t["name"], t["shape"]) is not None for t in d.meta["table"])
        lines.append(f"packing: this machine runs {here} by default: {len(marked)} of {layers} layer weights "
                     f"repacked at open" + (", all read in place from the file" if not marked else
                                           " (marked below)" if len(marked) == layers else
                                           " (marked below), the rest read in place"))
    if tensors:
        w = max([len(t["name"]) for t in d.meta["table"]] + [4])
        lines.append(f"  {'name':{w}s}  {'dtype':5s} {'shape':22s} {'offset':>10s} {'bytes':>10s}  notes")
        for t in d.meta["table"]:
            shape = "[" + ", ".join(str(s) for s in t["shape"]) + "]"
            notes = []
            if t["packing"] != "reference":
                notes.append(f"packed {t['packing']}")
            if here is not None and dvo_packing.repacked_at_open(t["name"], t["shape"], t["dtype"], t["packing"],
                                                                 here):
                notes.append(f"repacked at open for {here}")
            if t["quant"] is not None:
                q = t["quant"]
                notes.append(f"per-channel scales {q['scale'].min():.3g}..{q['scale'].max():.3g}")
                notes.append(f"input_scale {q['input_scale']:.4g}" if q["input_scale"] > 0 else "dynamic activations")
            lines.append(f"  {t['name']:{w}s}  {t['dtype']:5s} {shape:22s} {t['data_offset']:>10d} {t['data_size']:>10d}"
                         + ("  " + ", ".join(notes) if notes else ""))
    return "\n".join(lines)


def main(argv: Sequence[str] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 1 or argv[0].startswith("-"):
        print("usage: dvo_format.py FILE.dvo   (prints preamble, hparams and tensor table)", file=sys.stderr)
        return 2
    try:
        print(describe(argv[0]))
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (OSError, ValueError) as e:
        print(f"dvo_format: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
