"""converter/dvo_convert.py and converter/dvo_format.py: layout, round trip, checkpoint layouts, errors.

The expected values here are computed independently of the converter: the preamble is parsed
with struct, the stored layouts with explicit torch permutes and index checks, the cosine
embeddings with crocodvo.pos_embed.
"""
from __future__ import annotations

import argparse
import functools
import os
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
import torch
from torch import nn

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
for p in (os.path.join(ROOT, "models"), os.path.join(ROOT, "converter")):
    if p not in sys.path:
        sys.path.insert(0, p)

import dvo_convert  # noqa: E402
import dvo_format  # noqa: E402
from crocodvo.config import VARIANTS, config_from_dict, config_to_dict, get_config  # noqa: E402
from crocodvo.model import CroCoDVO, randomize_for_tests  # noqa: E402
from crocodvo.pos_embed import cosine_pos_embed_2d  # noqa: E402

CLI = os.path.join(ROOT, "converter", "dvo_convert")
torch.set_num_threads(2)


@functools.lru_cache(maxsize=None)
def _model(variant: str, pos_embed: str = "cosine", seed: int = 3, **overrides):
    cfg = get_config("crocodvo-tiny", variant, pos_embed=pos_embed, **overrides)
    return cfg, randomize_for_tests(CroCoDVO(cfg), seed).eval()


def training_ckpt(variant="dvo+dpt+ad", pos_embed="cosine", **overrides):
    cfg, m = _model(variant, pos_embed, **overrides)
    return {"model": {k: v.clone() for k, v in m.state_dict().items()}, "dvo_config": config_to_dict(cfg)}


def croco_backbone_cfg(variant, pos_embed="cosine"):
    """A tiny config CroCo's kwargs can express (one mlp_ratio for encoder and decoder)."""
    return get_config("crocodvo-tiny", variant, pos_embed=pos_embed, enc_mlp_dim=96, dec_mlp_dim=96)


CROCO_KWARGS = dict(img_size=(80, 112), patch_size=16, enc_embed_dim=24, enc_depth=4, enc_num_heads=2,
                    dec_embed_dim=24, dec_depth=4, dec_num_heads=3, mlp_ratio=4.0)


def official_sd(variant, pos_embed="cosine", seed=5):
    cfg = croco_backbone_cfg(variant, pos_embed)
    m = randomize_for_tests(CroCoDVO(cfg), seed)
    return cfg, {k: v.clone() for k, v in m.state_dict().items()}


def raw_preamble(path):
    with open(path, "rb") as f:
        raw = f.read()
    fields = struct.unpack_from("<8sHHIQQQQQII", raw, 0)
    names = ("magic", "major", "minor", "preamble_size", "fb_offset", "fb_size", "data_offset",
             "data_size", "file_size", "flags", "crc")
    return raw, dict(zip(names, fields))


def expected_stored(model):
    """name -> tensor in the documented stored layout, by explicit permutes."""
    kind = {}
    for mname, m in model.named_modules():
        if isinstance(m, nn.ConvTranspose2d):
            kind[mname + ".weight"] = "convT"
        elif isinstance(m, nn.Conv2d):
            kind[mname + ".weight"] = "conv"
    out = {}
    for k, v in model.state_dict().items():
        if kind.get(k) == "conv":
            v = v.permute(0, 2, 3, 1)      # OIHW -> OHWI
        elif kind.get(k) == "convT":
            v = v.permute(2, 3, 1, 0)      # [I, O, kh, kw] -> [kh, kw, O, I]
        out[k] = v.contiguous().numpy()
    return out, kind


def convert(ckpt, tmp_path, fname="m.dvo", **kw):
    out = str(tmp_path / fname)
    res = dvo_convert.convert(ckpt, out, **kw)
    return out, res


def run_cli(*args):
    return subprocess.run([CLI, *map(str, args)], capture_output=True, text=True, timeout=120)


# ---- round trip and file layout -----------------------------------------------------------

@pytest.mark.parametrize("variant,pos_embed", [(v, "cosine") for v in VARIANTS] + [("dvo+dpt+ad", "RoPE100"),
                                                                                   ("dvo", "RoPE100")])
def test_round_trip_every_variant(tmp_path, variant, pos_embed):
    cfg, model = _model(variant, pos_embed)
    out, res = convert(training_ckpt(variant, pos_embed), tmp_path)
    d = dvo_format.read_dvo(out)
    want, kind = expected_stored(model)
    assert list(d.tensors) == list(model.state_dict())          # state-dict order
    for k, v in want.items():
        assert d.tensors[k].shape == v.shape, k
        assert d.tensors[k].dtype == np.float32
        np.testing.assert_array_equal(d.tensors[k], v, err_msg=k)
    assert config_from_dict(d.config_dict()) == cfg
    assert d.meta["name"] == cfg.name and d.meta["variant"] == variant
    assert d.meta["producer"] == "dvo_convert 0.1"
    assert res.tensors == len(want) and res.layout == "training"
    # Layout spot checks by index, independent of the permute above.
    w = model.patch_embed.proj.weight.detach().numpy()
    assert d.tensors["patch_embed.proj.weight"].shape == (cfg.enc_dim, 16, 16, 3)
    assert d.tensors["patch_embed.proj.weight"][5, 7, 2, 1] == w[5, 1, 7, 2]
    if cfg.depth_head == "dpt":
        assert "convT" in kind.values()
        t = model.depth_head.act_postprocess[0][1].weight.detach().numpy()  # [I, O, 4, 4]
        s = d.tensors["depth_head.act_postprocess.0.1.weight"]
        assert s.shape == (4, 4, t.shape[1], t.shape[0])
        assert s[3, 1, 2, 5] == t[5, 2, 3, 1]
    if pos_embed == "cosine":
        assert d.hparams["pos_embed"] == "cosine" and d.hparams["rope_base"] == 0.0
    else:
        assert d.hparams["pos_embed"] == "RoPE" and d.hparams["rope_base"] == 100.0
        assert "enc_pos_embed" not in d.tensors


def test_alignment_and_padding(tmp_path):
    out, _ = convert(training_ckpt("dvo+dpt+ad"), tmp_path)
    raw, p = raw_preamble(out)
    d = dvo_format.read_dvo(out)
    assert p["data_offset"] % 64 == 0
    end = 0
    for t in sorted(d.meta["table"], key=lambda t: t["data_offset"]):
        assert t["data_offset"] % 64 == 0, t["name"]
        assert t["data_size"] == 4 * int(np.prod(t["shape"]))
        gap = raw[p["data_offset"] + end: p["data_offset"] + t["data_offset"]]
        assert gap == b"\0" * len(gap) and len(gap) < 64
        end = t["data_offset"] + t["data_size"]
    assert end == p["data_size"]
    # File order is state-dict order, offsets increase.
    offs = [t["data_offset"] for t in d.meta["table"]]
    assert offs == sorted(offs)
    pad = raw[64 + p["fb_size"]: p["data_offset"]]
    assert pad == b"\0" * len(pad)


def test_preamble_fields_and_crc(tmp_path):
    out, _ = convert(training_ckpt("dvo"), tmp_path)
    raw, p = raw_preamble(out)
    assert p["magic"] == b"CROCODVO"
    assert (p["major"], p["minor"]) == (1, 0)
    assert p["preamble_size"] == 64 and p["fb_offset"] == 64
    assert p["data_offset"] >= p["fb_offset"] + p["fb_size"]
    assert p["file_size"] == p["data_offset"] + p["data_size"] == len(raw) == os.path.getsize(out)
    assert p["flags"] == 0
    assert p["crc"] == zlib.crc32(raw[:60])
    assert raw[64 + 4: 64 + 8] == b"DVOM"                      # flatbuffer file identifier
    from dvo.fb.Model import Model
    m = Model.GetRootAs(raw[64: 64 + p["fb_size"]], 0)
    assert m.Name() == b"crocodvo-tiny" and m.Variant() == b"dvo"
    assert m.Hparams().ImgWidth() == 112 and m.Hparams().ImgHeight() == 80
    assert b"training layout" in m.Description()


def test_conversion_is_deterministic(tmp_path):
    a, _ = convert(training_ckpt("dvo+dpt"), tmp_path, "a.dvo")
    b, _ = convert(training_ckpt("dvo+dpt"), tmp_path, "b.dvo")
    assert open(a, "rb").read() == open(b, "rb").read()


def test_write_dvo_rejects_non_float32(tmp_path):
    cfg = get_config("crocodvo-tiny", "dvo")
    with pytest.raises(ValueError, match="'x'.*float64"):
        dvo_format.write_dvo(str(tmp_path / "x.dvo"), cfg, [("x", np.zeros(3))])


# ---- checkpoint layouts -------------------------------------------------------------------

def test_training_layout_from_file(tmp_path):
    from crocodvo.checkpoint import save_training_checkpoint
    cfg, model = _model("dvo+ad", "RoPE100")
    path = tmp_path / "ckpt.pth"
    save_training_checkpoint(str(path), model, cfg)
    out, res = convert(str(path), tmp_path)
    d = dvo_format.read_dvo(out)
    assert res.layout == "training" and "ckpt.pth" in d.meta["description"]
    assert config_from_dict(d.config_dict()) == cfg
    np.testing.assert_array_equal(d.tensors["enc_blocks.2.adapter.up_proj.weight"],
                                  model.enc_blocks[2].adapter.up_proj.weight.detach().numpy())


def _check_official(tmp_path, ckpt, cfg, sd, layout, **kw):
    out, res = convert(ckpt, tmp_path, **kw)
    d = dvo_format.read_dvo(out)
    assert res.layout == layout
    got = config_from_dict(d.config_dict())
    for f in ("enc_dim", "enc_depth", "enc_heads", "enc_mlp_dim", "dec_dim", "dec_depth", "dec_heads",
              "dec_mlp_dim", "img_height", "img_width", "pos_embed", "depth_head", "adapter_dim",
              "pose_hidden_dim", "variant"):
        assert getattr(got, f) == getattr(cfg, f), f
    if cfg.depth_head == "dpt":
        for f in ("dpt_hooks", "dpt_layer_dims", "dpt_feature_dim", "dpt_last_dim"):
            assert getattr(got, f) == getattr(cfg, f), f
    k = "dec_blocks.1.cross_attn.projk.weight"
    np.testing.assert_array_equal(d.tensors[k], sd[k].numpy())
    return d, res


@pytest.mark.parametrize("variant", ["dvo+dpt+ad", "dvo"])
def test_croco_kwargs_layout(tmp_path, variant):
    cfg, sd = official_sd(variant)
    ckpt = {"model": sd, "croco_kwargs": dict(CROCO_KWARGS, pos_embed="cosine")}
    _check_official(tmp_path, ckpt, cfg, sd, "croco_kwargs")


def test_croco_kwargs_rope_and_dpt_e_via_variant(tmp_path):
    cfg, sd = official_sd("dvo-dpt(e)", "RoPE100")
    ckpt = {"model": sd, "croco_kwargs": dict(CROCO_KWARGS, pos_embed="RoPE100")}
    # enc_dim == dec_dim: the hooks cannot be read from the shapes, --variant selects them.
    d, _ = _check_official(tmp_path, ckpt, cfg, sd, "croco_kwargs", variant="dvo-dpt(e)")
    assert d.hparams["dpt_hooks"] == (0, 1, 2, 3)
    d, _ = _check_official(tmp_path, ckpt, cfg.replace(dpt_hooks=(1, 2, 3, 5), variant="dvo+dpt"), sd,
                           "croco_kwargs", dpt_hooks="1,2,3,5")
    assert d.hparams["dpt_hooks"] == (1, 2, 3, 5)


@pytest.mark.parametrize("variant", ["dvo-dpt(e)", "dvo+dpt", "dvo+dpt(e)+ad"])
def test_dpt_hooks_inferred_from_widths_when_enc_and_dec_differ(tmp_path, variant):
    cfg = get_config("crocodvo-tiny", variant, enc_mlp_dim=96, dec_dim=12, dec_heads=3, dec_mlp_dim=48)
    sd = {k: v.clone() for k, v in randomize_for_tests(CroCoDVO(cfg), 9).state_dict().items()}
    kwargs = dict(CROCO_KWARGS, dec_embed_dim=12, dec_num_heads=3, pos_embed="cosine")
    d, res = _check_official(tmp_path, {"model": sd, "croco_kwargs": kwargs}, cfg, sd, "croco_kwargs")
    assert d.hparams["dpt_hooks"] == ((0, 1, 2, 3) if "(e)" in variant else (4, 5, 6, 7))
    assert d.meta["variant"] == variant


def test_name_flag_and_unknown_backbone_name(tmp_path):
    cfg, sd = official_sd("dvo")
    ckpt = {"model": sd, "croco_kwargs": dict(CROCO_KWARGS, pos_embed="cosine")}
    out, _ = convert(ckpt, tmp_path)
    assert dvo_format.read_dvo(out).meta["name"] == "crocodvo-custom"   # tiny with mlp_ratio 4 is no named config
    out, res = convert(ckpt, tmp_path, "n.dvo", name="robot-v3")
    assert dvo_format.read_dvo(out).meta["name"] == "robot-v3" and res.cfg.name == "robot-v3"


def test_args_string_layout(tmp_path):
    cfg, sd = official_sd("dvo+dpt")
    kw = ", ".join(f"{k}={v!r}" for k, v in CROCO_KWARGS.items())
    ckpt = {"model": sd, "args": argparse.Namespace(model=f"CroCoNet({kw}, pos_embed='cosine')", lr=1e-4)}
    _check_official(tmp_path, ckpt, cfg, sd, "args")


def test_ddp_prefix_and_pretraining_keys(tmp_path):
    cfg, sd = official_sd("dvo+ad")
    ddp = {"module." + k: v for k, v in sd.items()}
    ddp["module.mask_token"] = torch.zeros(1, 1, 24)
    ddp["module.prediction_head.weight"] = torch.zeros(16 * 16 * 3, 24)
    ddp["module.prediction_head.bias"] = torch.zeros(16 * 16 * 3)
    ckpt = {"model": ddp, "croco_kwargs": dict(CROCO_KWARGS, pos_embed="cosine")}
    d, res = _check_official(tmp_path, ckpt, cfg, sd, "croco_kwargs")
    assert "mask_token" not in d.tensors and not any(k.startswith("prediction_head") for k in d.tensors)
    assert any("module." in n for n in res.notes)
    assert any("pretraining-only" in n and "mask_token" in n for n in res.notes)


@functools.lru_cache(maxsize=None)
def _v1_base_sd():
    """CroCo v1 defaults: ViT-B/16 encoder, 512x8 decoder, 224x224, cosine; a linear DVO head."""
    cfg = get_config("crocodvo-base", "dvo", img_height=224, img_width=224)
    return cfg, CroCoDVO(cfg).state_dict()


def test_v1_layout(tmp_path):
    cfg, sd = _v1_base_sd()
    d, res = _check_official(tmp_path, {"model": sd}, cfg, sd, "v1")
    assert d.tensors["enc_pos_embed"].shape == (196, 768)
    assert d.meta["name"] == "crocodvo-base"
    assert res.parameters == sum(v.numel() for v in sd.values())
    os.remove(res.path)   # 350 MB: pytest keeps the last runs' tmp dirs


def test_bare_state_dict_layout(tmp_path):
    """A bare state dict is the same "neither" case (CroCo v1 defaults): a tiny model's tensors
    are checked against the ViT-B defaults, so the error proves the path was taken."""
    _, sd = official_sd("dvo")
    with pytest.raises(dvo_convert.ConvertError, match=r"'enc_pos_embed' has shape \[35, 24\].*expects \[196, 768\]"):
        convert(sd, tmp_path)
    assert dvo_convert.detect_layout(sd) == "bare"


def test_meta_built_reference_matches_a_real_one():
    for v in VARIANTS:
        cfg = get_config("crocodvo-tiny", v)
        real, meta = CroCoDVO(cfg), dvo_convert.expected_model(cfg)
        a, b = real.state_dict(), meta.state_dict()
        assert list(a) == list(b)
        assert all(a[k].shape == b[k].shape for k in a)
        assert [type(m) for m in real.modules()] == [type(m) for m in meta.modules()]
        np.testing.assert_array_equal(a["enc_pos_embed"].numpy(), b["enc_pos_embed"].numpy())


def test_v1_defaults_name_the_mis_shaped_tensor(tmp_path):
    _, sd = official_sd("dvo")
    del sd["enc_pos_embed"], sd["dec_pos_embed"]    # else they are the first mis-shaped tensors
    with pytest.raises(dvo_convert.ConvertError, match=r"patch_embed\.proj\.weight.*\[24, 3, 16, 16\].*\[768, 3, 16, 16\]"):
        convert({"model": sd}, tmp_path)


# ---- errors -------------------------------------------------------------------------------

def test_missing_tensor_is_named(tmp_path):
    ck = training_ckpt("dvo+dpt+ad")
    del ck["model"]["dec_blocks.2.norm_y.bias"]
    with pytest.raises(dvo_convert.ConvertError, match=r"missing tensor 'dec_blocks\.2\.norm_y\.bias' \[24\]"):
        convert(ck, tmp_path)


def test_unexpected_tensor_is_named(tmp_path):
    ck = training_ckpt("dvo")
    ck["model"]["enc_blocks.0.extra.weight"] = torch.zeros(3, 3)
    with pytest.raises(dvo_convert.ConvertError, match=r"unexpected tensor 'enc_blocks\.0\.extra\.weight' \[3, 3\]"):
        convert(ck, tmp_path)


def test_mis_shaped_tensor_names_both_shapes(tmp_path):
    ck = training_ckpt("dvo+ad")
    ck["model"]["dec_blocks.1.mlp.fc1.weight"] = torch.zeros(44, 25)
    with pytest.raises(dvo_convert.ConvertError,
                       match=r"'dec_blocks\.1\.mlp\.fc1\.weight' has shape \[44, 25\].*expects \[44, 24\]"):
        convert(ck, tmp_path)


def test_variant_flag_must_match_the_tensors(tmp_path):
    cfg, sd = official_sd("dvo+dpt")
    ckpt = {"model": sd, "croco_kwargs": dict(CROCO_KWARGS, pos_embed="cosine")}
    with pytest.raises(dvo_convert.ConvertError, match="needs a linear depth head"):
        convert(ckpt, tmp_path, variant="dvo")
    with pytest.raises(dvo_convert.ConvertError, match="needs adapters"):
        convert(ckpt, tmp_path, variant="dvo+dpt+ad")


def test_cli_errors_exit_2_with_one_line(tmp_path):
    ck = training_ckpt("dvo")
    del ck["model"]["pose_head.fc2.bias"]
    path = tmp_path / "bad.pth"
    torch.save(ck, path)
    r = run_cli(path, "-o", tmp_path / "bad.dvo")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "pose_head.fc2.bias" in r.stderr
    assert not (tmp_path / "bad.dvo").exists()

    good = tmp_path / "good.pth"
    torch.save(training_ckpt("dvo"), good)
    r = run_cli(good, "-o", tmp_path / "x.dvo", "--precision", "int8", "--stage-precision", "bogus=fp16")
    assert r.returncode == 2 and "bogus: unknown stage" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = run_cli(tmp_path / "nope.pth", "-o", tmp_path / "x.dvo")
    assert r.returncode == 2 and "no such checkpoint" in r.stderr
    assert not (tmp_path / "x.dvo").exists()


def test_precision_and_resolution_errors(tmp_path):
    ck = training_ckpt("dvo")
    with pytest.raises(dvo_convert.ConvertError, match="--stage-precision encoder=int4: precision must be one of"):
        convert(ck, tmp_path, precision="fp16", stage_precision="encoder=int4")
    with pytest.raises(dvo_convert.ConvertError, match="--precision bf16: expected one of"):
        convert(ck, tmp_path, precision="bf16")
    with pytest.raises(dvo_convert.ConvertError, match=r"112x72: both must be positive multiples of the patch size 16"):
        convert(ck, tmp_path, height=72)
    assert not (tmp_path / "m.dvo").exists()


def test_cli_summary_quiet_and_inspect(tmp_path):
    good = tmp_path / "good.pth"
    torch.save(training_ckpt("dvo+dpt", "RoPE100"), good)
    r = run_cli(good, "-o", tmp_path / "a.dvo")
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip()
    assert "\n" not in line
    size = os.path.getsize(tmp_path / "a.dvo")
    for s in (f"{size} bytes", "dvo+dpt", "112x80", "tensors"):
        assert s in line, s
    r = run_cli(good, "-o", tmp_path / "b.dvo", "--quiet")
    assert r.returncode == 0 and r.stdout == "" and r.stderr == ""
    r = run_cli("--inspect", tmp_path / "a.dvo")
    assert r.returncode == 0
    assert "depth_head.act_postprocess.0.1.weight" in r.stdout and "RoPE" in r.stdout
    assert "[4, 4, 8, 8]" in r.stdout


# ---- resolution override ------------------------------------------------------------------

def test_resolution_override_recomputes_cosine_embeddings(tmp_path):
    cfg, _ = _model("dvo+dpt+ad")
    out, res = convert(training_ckpt("dvo+dpt+ad"), tmp_path, height=64, width=160)
    d = dvo_format.read_dvo(out)
    assert (d.hparams["img_height"], d.hparams["img_width"]) == (64, 160)
    np.testing.assert_array_equal(d.tensors["enc_pos_embed"], cosine_pos_embed_2d(cfg.enc_dim, 4, 10).numpy())
    np.testing.assert_array_equal(d.tensors["dec_pos_embed"], cosine_pos_embed_2d(cfg.dec_dim, 4, 10).numpy())
    assert d.tensors["enc_pos_embed"].shape == (40, 24)
    assert any("recomputed" in n for n in res.notes)
    # Same token count, transposed grid: still a different grid, still recomputed.
    out, _ = convert(training_ckpt("dvo"), tmp_path, "t.dvo", height=112, width=80)
    np.testing.assert_array_equal(dvo_format.read_dvo(out).tensors["enc_pos_embed"],
                                  cosine_pos_embed_2d(24, 7, 5).numpy())


def test_same_grid_keeps_stored_embeddings(tmp_path):
    ck = training_ckpt("dvo")
    # Perturb the stored embedding so that "kept" and "recomputed" differ.
    ck["model"]["enc_pos_embed"] = ck["model"]["enc_pos_embed"] + 0.25
    out, res = convert(ck, tmp_path, height=80, width=112)
    d = dvo_format.read_dvo(out)
    np.testing.assert_array_equal(d.tensors["enc_pos_embed"], ck["model"]["enc_pos_embed"].numpy())
    assert not any("recomputed" in n for n in res.notes)


def test_rope_resolution_override_changes_hparams_only(tmp_path):
    out, _ = convert(training_ckpt("dvo", "RoPE100"), tmp_path, width=160)
    d = dvo_format.read_dvo(out)
    assert (d.hparams["img_height"], d.hparams["img_width"]) == (80, 160)
    _, model = _model("dvo", "RoPE100")
    assert list(d.tensors) == list(model.state_dict())


# ---- reader validation --------------------------------------------------------------------

@pytest.fixture()
def good_file(tmp_path):
    out, _ = convert(training_ckpt("dvo"), tmp_path, "good.dvo")
    return out


def _rewrite(src, dst, mutate, fix_crc=True):
    raw = bytearray(open(src, "rb").read())
    mutate(raw)
    if fix_crc:
        raw[60:64] = struct.pack("<I", zlib.crc32(bytes(raw[:60])))
    with open(dst, "wb") as f:
        f.write(raw)
    return dst


def test_reader_accepts_the_good_file(good_file):
    assert len(dvo_format.read_dvo(good_file).tensors) == 160


def test_reader_rejects_truncated(good_file, tmp_path):
    raw = open(good_file, "rb").read()
    bad = tmp_path / "trunc.dvo"
    bad.write_bytes(raw[:-10])
    with pytest.raises(ValueError, match="truncated"):
        dvo_format.read_dvo(str(bad))
    bad.write_bytes(raw[:40])
    with pytest.raises(ValueError, match="shorter than the 64-byte preamble"):
        dvo_format.read_dvo(str(bad))


def test_reader_rejects_wrong_magic(good_file, tmp_path):
    bad = _rewrite(good_file, str(tmp_path / "magic.dvo"), lambda r: r.__setitem__(slice(0, 8), b"CROCODV0"))
    with pytest.raises(ValueError, match="magic"):
        dvo_format.read_dvo(bad)


def test_reader_rejects_newer_major(good_file, tmp_path):
    bad = _rewrite(good_file, str(tmp_path / "v2.dvo"), lambda r: r.__setitem__(slice(8, 12), struct.pack("<HH", 2, 3)))
    with pytest.raises(ValueError, match=r"version 2\.3 is newer than this reader's 1\.1"):
        dvo_format.read_dvo(bad)
    # A newer minor is fine (additive).
    ok = _rewrite(good_file, str(tmp_path / "v1_7.dvo"), lambda r: r.__setitem__(slice(8, 12), struct.pack("<HH", 1, 7)))
    assert dvo_format.read_dvo(ok).preamble["version_minor"] == 7


def test_reader_rejects_bad_crc(good_file, tmp_path):
    def flip(r):
        r[56] ^= 1   # flags, covered by the crc
    bad = _rewrite(good_file, str(tmp_path / "crc.dvo"), flip, fix_crc=False)
    with pytest.raises(ValueError, match="crc32 mismatch"):
        dvo_format.read_dvo(bad)


def test_reader_rejects_misaligned_data_offset(good_file, tmp_path):
    def shift(r):
        d_off, d_size = struct.unpack_from("<QQ", r, 32)
        struct.pack_into("<QQQ", r, 32, d_off - 8, d_size + 8, d_off + d_size)
    bad = _rewrite(good_file, str(tmp_path / "align.dvo"), shift)
    with pytest.raises(ValueError, match="not a multiple of 64"):
        dvo_format.read_dvo(bad)


# ---- repacking a .dvo ---------------------------------------------------------------------------

ZOO = os.path.join(ROOT, "models", "zoo")


@pytest.mark.parametrize("bundled", ["crocodvo-small-trained.dvo", "crocodvo-small-trained-int8.dvo"])
def test_repacking_a_dvo_packs_every_layer_and_round_trips_byte_for_byte(tmp_path, bundled):
    import dvo_packing
    src = os.path.join(ZOO, bundled)
    for family in ("x86_vnni", "arm_dotprod"):
        packed = tmp_path / f"{family}.dvo"
        r = run_cli(src, "-o", packed, "--pack", family)
        assert r.returncode == 0, r.stderr
        for t in dvo_format.read_dvo(str(packed)).meta["table"]:
            kind = dvo_packing.layer_kind(t["name"], t["shape"])
            kept_plain = kind is None or (kind == "conv" and dvo_packing.conv_packed_bytes(
                family, t["dtype"], t["shape"][0], t["shape"][1], t["shape"][3]) == 0)
            assert t["packing"] == ("reference" if kept_plain else family), t["name"]
        back = tmp_path / f"{family}-plain.dvo"
        r = run_cli(packed, "-o", back)
        assert r.returncode == 0, r.stderr
        with open(src, "rb") as a, open(back, "rb") as b:
            assert a.read() == b.read(), f"{bundled} -> {family} -> plain is not the original file"


def test_repacking_equals_converting_with_pack(tmp_path):
    ckpt = os.path.join(ZOO, "crocodvo-small-trained.pth")
    dvo_convert.convert(ckpt, str(tmp_path / "converted.dvo"), pack="x86_avx2")
    r = run_cli(os.path.join(ZOO, "crocodvo-small-trained.dvo"), "-o", tmp_path / "repacked.dvo", "--pack", "x86_avx2")
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "converted.dvo", "rb") as a, open(tmp_path / "repacked.dvo", "rb") as b:
        assert a.read() == b.read()


def test_a_dvo_input_takes_only_pack(tmp_path):
    r = run_cli(os.path.join(ZOO, "crocodvo-small-trained.dvo"), "-o", tmp_path / "x.dvo", "--precision", "int8")
    assert r.returncode == 2 and "only repacked" in r.stderr and "--precision" in r.stderr, r.stderr
    assert not os.path.exists(tmp_path / "x.dvo")
