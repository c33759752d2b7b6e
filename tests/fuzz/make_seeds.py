#!/usr/bin/env -S /usr/bin/python3
"""Seed inputs for the libFuzzer harnesses (docs/RELIABILITY.md).

    /usr/bin/python3 tests/fuzz/make_seeds.py OUT_DIR

Writes OUT_DIR/model_open/, OUT_DIR/push_frame/ and OUT_DIR/session_options/, and the micro
models to tests/fuzz/models/ (committed: fuzz_push_frame runs its frames on them and on one golden
model, fuzz_session_options on them):

* model_open: micro CroCo-DVO models (14-60 KB, random weights, converted by dvo_convert) for
  the linear / DPT / DPT(E) heads, cosine / RoPE, with and without adapters, plus truncated and
  bit-flipped copies of each, a golden model's first 4 KB, and the regression inputs of crashes
  fuzzing found (regress-*). The golden models themselves (300-390 KB) are seeds of the long runs
  (scripts/ci_fuzz.sh --long), not of the committed corpus.
* push_frame: inputs in fuzz_push_frame.cc's layout (header, then pixel bytes) for model-size,
  resized, padded and refused frames, with and without the pose refinement.
* session_options: inputs in fuzz_session_options.cc's layout (the options' raw fields, then
  pixel bytes): plain options, the self-check and the refinement on with a real camera's
  intrinsics, intrinsics NaN / infinite / zero / negative, caller arenas exact, short, misaligned,
  absurd thread counts and sizes, resets between frames.

The committed corpus (tests/fuzz/corpus/) is these seeds and what fuzzing found, minimised with
libFuzzer's -merge=1 (scripts/ci_fuzz.sh --merge).
"""
from __future__ import annotations

import os
import random
import struct
import sys
import tempfile
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
for _p in (os.path.join(ROOT, "models"), os.path.join(ROOT, "converter")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

MICRO = dict(enc_dim=8, enc_heads=2, enc_mlp_dim=8, dec_dim=8, dec_heads=2, dec_mlp_dim=8,
             enc_depth=1, dec_depth=1, adapter_dim=2, pose_hidden_dim=4,
             dpt_layer_dims=(4, 4, 4, 4), dpt_feature_dim=4, dpt_last_dim=2)

# (file name, variant, pos_embed, overrides)
MODELS = [
    ("linear-cosine", "dvo", "cosine", dict(patch_size=4, img_height=8, img_width=12)),
    ("linear-ad-rope", "dvo+ad", "RoPE100", dict(patch_size=4, img_height=12, img_width=8)),
    ("dpt-ad-rope", "dvo+dpt+ad", "RoPE100", dict(img_height=32, img_width=48, dpt_hooks=(0, 1, 1, 1))),
    ("dpte-cosine", "dvo-dpt(e)", "cosine", dict(img_height=48, img_width=32, dpt_hooks=(0, 0, 0, 0))),
]


def micro_models(tmp: str):
    import torch
    from crocodvo.checkpoint import save_training_checkpoint
    from crocodvo.config import get_config
    from crocodvo.model import CroCoDVO, randomize_for_tests
    from dvo_convert import convert

    out = []
    for i, (name, variant, pos, extra) in enumerate(MODELS):
        torch.manual_seed(i)
        fields = dict(MICRO, **extra)
        if not variant.endswith("+ad"):
            fields["adapter_dim"] = 0
        cfg = get_config("crocodvo-tiny", variant, pos_embed=pos, **fields)
        model = randomize_for_tests(CroCoDVO(cfg), 100 + i).eval()
        ckpt = os.path.join(tmp, name + ".pth")
        dvo = os.path.join(tmp, name + ".dvo")
        save_training_checkpoint(ckpt, model, cfg)
        convert(ckpt, dvo, quiet=True)
        with open(dvo, "rb") as f:
            out.append((name, f.read()))
    return out


def _u32(b, at):
    return struct.unpack_from("<I", b, at)[0]


def _table_fields(fb, table: int):
    """Field offsets (0 = absent) of the flatbuffers table at `table`, in schema order."""
    vtable = table - struct.unpack_from("<i", fb, table)[0]
    vt_bytes = struct.unpack_from("<H", fb, vtable)[0]
    return [struct.unpack_from("<H", fb, vtable + 4 + 2 * i)[0] for i in range((vt_bytes - 4) // 2)]


def misaligned_shape(data: bytes) -> bytes:
    """Regression input of the misaligned shape read fuzz_model_open found. A tensor's shape
    offset moved 4 bytes on puts the int64 elements it names at 4 mod 8 (the flatbuffers verifier
    checks only the 4-byte length's alignment; the length read there is the low half of the first
    dimension). That tensor is swapped to the front of the list and the data section cut to
    nothing: the old runtime read the first tensor's shape before any tensor data. Preamble
    checksum recomputed."""
    fb_offset, fb_size = struct.unpack_from("<QQ", data, 16)
    fb = bytearray(data[fb_offset:fb_offset + fb_size])
    root = _u32(fb, 0)
    tensors_field = root + _table_fields(fb, root)[5]  # Model.tensors
    tensors = tensors_field + _u32(fb, tensors_field)
    entry = [tensors + 4 + 4 * i for i in range(_u32(fb, tensors))]
    table = [e + _u32(fb, e) for e in entry]
    for k, t in enumerate(table):  # the first tensor whose moved shape stays inside the metadata
        field = t + _table_fields(fb, t)[1]  # Tensor.shape
        shape = field + _u32(fb, field)
        assert (fb_offset + shape + 4) % 8 == 0, "the builder aligns int64 elements"
        moved_len = struct.unpack_from("<q", fb, shape + 4)[0] & 0xFFFFFFFF
        if shape + 8 + 8 * moved_len <= len(fb):
            break
    else:
        raise ValueError("no shape vector to misalign")
    struct.pack_into("<I", fb, field, _u32(fb, field) + 4)
    # Tables lie after the vector that lists them: both offsets still point forward.
    struct.pack_into("<I", fb, entry[0], table[k] - entry[0])
    struct.pack_into("<I", fb, entry[k], table[0] - entry[k])
    data_offset = (fb_offset + fb_size + 63) // 64 * 64
    out = bytearray(data[:fb_offset]) + fb
    out += bytes(data_offset - len(out))
    struct.pack_into("<QQQ", out, 32, data_offset, 0, data_offset)  # data offset, data size, file size
    struct.pack_into("<I", out, 60, zlib.crc32(bytes(out[:60])))
    return bytes(out)


def push_frame_input(model: int, width: int, height: int, bgr: bool, pad: int, frames: int, flags: int,
                     pixels: bytes) -> bytes:
    # fuzz_push_frame.cc: u8 model, u16 width, u16 height, u8 format|pad, u8 frames, u8 flags, pixels
    return struct.pack("<BHHBBB", model, width, height, (pad << 1) | int(bgr), frames, flags) + pixels


def session_options_input(model: int, threads: int, width: int, height: int, pixel_format: int, self_check: int,
                          pose_refine: int, intrinsics, arena: int, frames: int, resets: int, pixels: bytes) -> bytes:
    # fuzz_session_options.cc: u8 model, i8 threads, i16 w, i16 h, u8 format, u8 self_check,
    # u8 pose_refine, 4 x f32 fx fy cx cy, u8 arena mode, u8 frames, u8 reset mask, pixels
    return struct.pack("<BbhhBBB4fBBB", model, threads, width, height, pixel_format, self_check, pose_refine,
                       *intrinsics, arena, frames, resets) + pixels


def session_options_seeds(rng: random.Random):
    camera = (10.0, 10.0, 5.5, 3.5)  # linear-cosine is 12 x 8
    nan, inf = float("nan"), float("inf")
    px = bytes(rng.randrange(256) for _ in range(600))
    return [
        ("plain", session_options_input(0, 1, 0, 0, 0, 0, 0, (0, 0, 0, 0), 0, 2, 0, px)),
        ("two-threads-bgr-resized", session_options_input(1, 2, 16, 24, 1, 0, 0, (0, 0, 0, 0), 0, 3, 2, px)),
        ("self-check", session_options_input(0, 1, 0, 0, 0, 1, 0, camera, 0, 3, 0, px)),
        ("refine-caller-arena", session_options_input(0, 2, 24, 16, 0, 0, 1, camera, 1, 3, 4, px)),
        ("both-resets", session_options_input(2, 1, 0, 0, 1, 1, 1, (40.0, 40.0, 23.5, 15.5), 1, 4, 0b1010, px)),
        ("nan-intrinsics", session_options_input(0, 1, 0, 0, 0, 1, 0, (nan, 10.0, 5.5, 3.5), 0, 1, 0, px)),
        ("inf-intrinsics", session_options_input(0, 1, 0, 0, 0, 0, 1, (10.0, inf, 5.5, 3.5), 0, 1, 0, px)),
        ("zero-focal", session_options_input(1, 1, 0, 0, 0, 1, 1, (0.0, 0.0, 5.5, 3.5), 0, 1, 0, px)),
        ("negative-focal", session_options_input(1, 1, 0, 0, 0, 1, 0, (-10.0, 10.0, 5.5, 3.5), 0, 1, 0, px)),
        ("short-arena", session_options_input(3, 1, 0, 0, 0, 0, 0, (0, 0, 0, 0), 2, 1, 0, px)),
        ("misaligned-arena", session_options_input(3, 1, 0, 0, 0, 0, 0, (0, 0, 0, 0), 3 | (5 << 2), 1, 0, px)),
        ("zero-size-arena", session_options_input(0, 1, 0, 0, 0, 0, 0, (0, 0, 0, 0), 4, 1, 0, px)),
        ("absurd-threads", session_options_input(0, -1, 0, 0, 0, 0, 0, (0, 0, 0, 0), 0, 1, 0, px)),
        ("many-threads", session_options_input(0, 100, 0, 0, 0, 0, 0, (0, 0, 0, 0), 0, 1, 0, px)),
        ("negative-size", session_options_input(0, 1, -12, 8, 0, 0, 0, (0, 0, 0, 0), 0, 1, 0, px)),
        ("one-side-zero", session_options_input(0, 1, 12, 0, 0, 0, 0, (0, 0, 0, 0), 0, 1, 0, px)),
        ("unknown-format", session_options_input(0, 1, 0, 0, 7, 0, 0, (0, 0, 0, 0), 0, 1, 0, px)),
        ("flag-two", session_options_input(0, 1, 0, 0, 0, 2, 0, camera, 0, 1, 0, px)),
    ]


def main(argv) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    out_dir = argv[1]
    rng = random.Random(8)
    model_dir = os.path.join(out_dir, "model_open")
    frame_dir = os.path.join(out_dir, "push_frame")
    options_dir = os.path.join(out_dir, "session_options")
    for d in (model_dir, frame_dir, options_dir):
        os.makedirs(d, exist_ok=True)

    with tempfile.TemporaryDirectory() as tmp:
        models = micro_models(tmp)
    # The micro models are also fuzz_push_frame's models (fast frames: more inputs per second).
    models_dir = os.path.join(HERE, "models")
    os.makedirs(models_dir, exist_ok=True)
    for name, data in models:
        with open(os.path.join(model_dir, name + ".dvo"), "wb") as f:
            f.write(data)
        with open(os.path.join(models_dir, name + ".dvo"), "wb") as f:
            f.write(data)
        for cut in (63, 64, 200, len(data) // 2, len(data) - 1):
            with open(os.path.join(model_dir, f"{name}.cut{cut}"), "wb") as f:
                f.write(data[:cut])
        for k in range(3):
            b = bytearray(data)
            for _ in range(4):
                i = rng.randrange(64, len(b))
                b[i] ^= 1 << rng.randrange(8)
            with open(os.path.join(model_dir, f"{name}.flip{k}"), "wb") as f:
                f.write(bytes(b))
    # Regression inputs keep their names through --merge (scripts/ci_fuzz.sh).
    with open(os.path.join(model_dir, "regress-misaligned-shape"), "wb") as f:
        f.write(misaligned_shape(dict(models)["linear-cosine"]))
    # Golden preambles and metadata only (the first 4 KB): exercise the size checks.
    golden = os.path.join(ROOT, "tests", "golden", "dvo_dpt_ad-rope", "model.dvo")
    with open(golden, "rb") as f:
        head = f.read(4096)
    with open(os.path.join(model_dir, "golden-head"), "wb") as f:
        f.write(head)

    seeds = [
        ("model-size", push_frame_input(0, 112, 80, False, 0, 2, 0, bytes(rng.randrange(256) for _ in range(3000)))),
        ("resized-bgr", push_frame_input(1, 37, 23, True, 5, 2, 1, bytes(rng.randrange(256) for _ in range(500)))),
        ("tiny", push_frame_input(2, 1, 1, False, 0, 3, 2, b"\x00\xff\x80")),
        ("tall", push_frame_input(3, 2, 700, False, 3, 1, 0, bytes(range(256)))),
        ("refused", push_frame_input(0, 112, 80, False, 0, 2, 4, b"\x10" * 64)),
        ("empty-pixels", push_frame_input(1, 113, 81, True, 0, 2, 3, b"")),
        ("pose-refine", push_frame_input(0, 112, 80, False, 0, 3, 8, bytes(rng.randrange(256) for _ in range(3000)))),
        ("pose-refine-resized", push_frame_input(1, 37, 23, True, 2, 3, 9, bytes(rng.randrange(256) for _ in range(500)))),
    ]
    for name, data in seeds:
        with open(os.path.join(frame_dir, name), "wb") as f:
            f.write(data)
    options = session_options_seeds(rng)
    for name, data in options:
        with open(os.path.join(options_dir, name), "wb") as f:
            f.write(data)
    print(f"make_seeds: {len(os.listdir(model_dir))} model_open, {len(seeds)} push_frame and {len(options)} "
          f"session_options seeds in {out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
