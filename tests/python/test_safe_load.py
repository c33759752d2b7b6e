"""crocodvo.safe_load: checkpoints, pose priors and the CLIs that read them unpickle through an
allow-list. A crafted file whose unpickling would create a file (os.system, pathlib.Path.touch),
in either torch.save format and at any depth, is refused, naming what it named, and the file is
not created; every layout the project reads still loads, the same as plain torch.load."""
from __future__ import annotations

import argparse
import codecs
import io
import os
import pathlib
import shlex
import subprocess
import sys

import numpy as np
import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
for p in (os.path.join(ROOT, "models"), os.path.join(ROOT, "converter")):
    if p not in sys.path:
        sys.path.insert(0, p)

import dvo_convert  # noqa: E402
from crocodvo import config_to_dict, get_config, synthetic  # noqa: E402
from crocodvo.align import PosePrior, load_prior  # noqa: E402
from crocodvo.checkpoint import load_training_checkpoint  # noqa: E402
from crocodvo.model import CroCoDVO, randomize_for_tests  # noqa: E402
from crocodvo.safe_load import UnsafeCheckpointError, allowed_globals, load_checkpoint  # noqa: E402
from crocodvo.train import Trainer, make_train_config  # noqa: E402

CONVERT = os.path.join(ROOT, "converter", "dvo_convert")
SCRIPTS = os.path.join(ROOT, "scripts")
PRIORS = os.path.join(ROOT, "data", "priors")
ZOO_PTH = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.pth")


# ---- crafted files ------------------------------------------------------------------------
class SystemTouch:
    """Unpickles to os.system('touch PATH') (pickled as posix.system)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return os.system, (f"touch {shlex.quote(self.path)}",)


class PathTouch:
    """Unpickles to pathlib.Path(PATH).touch() (protocol 2 names builtins.getattr for it)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return pathlib.Path.touch, (pathlib.Path(self.path),)


PAYLOADS = {"system": (SystemTouch, "posix.system" if os.name == "posix" else "nt.system"),
            "path_touch": (PathTouch, "__builtin__.getattr")}
FORMATS = {"zip": True, "legacy": False}


def _tiny_training_ckpt():
    cfg = get_config("crocodvo-tiny", "dvo")
    return {"model": randomize_for_tests(CroCoDVO(cfg), 3).state_dict(), "dvo_config": config_to_dict(cfg)}


def _nest(where, payload):
    if where == "top":
        return payload
    if where == "model":                              # {'model': <payload>}, official layouts' key
        return {"model": payload, "args": argparse.Namespace(model="CroCoNet()")}
    ck = _tiny_training_ckpt()                         # a value inside a real state dict
    ck["model"]["pose_head.fc2.bias"] = payload
    return ck


def craft(tmp_path, payload="system", fmt="zip", where="model"):
    """(checkpoint path, marker path its unpickling would create, refused global's name)."""
    cls, name = PAYLOADS[payload]
    tag = f"{payload}-{fmt}-{where}"
    marker = tmp_path / f"created-by-{tag}"
    path = tmp_path / f"{tag}.pth"
    torch.save(_nest(where, cls(marker)), path, _use_new_zipfile_serialization=FORMATS[fmt])
    return path, marker, name


CASES = [(p, f, w) for p in PAYLOADS for f in FORMATS for w in ("top", "model", "state_dict")]


@pytest.mark.parametrize("payload,fmt,where", CASES)
def test_crafted_file_is_refused_naming_the_global_and_runs_nothing(tmp_path, payload, fmt, where):
    path, marker, name = craft(tmp_path, payload, fmt, where)
    with pytest.raises(UnsafeCheckpointError) as e:
        load_checkpoint(path)
    assert e.value.name == name
    assert str(e.value).startswith(f"{path}: refused to load '{name}': a checkpoint may only hold tensors")
    assert not marker.exists()
    for loader in (load_training_checkpoint, load_prior, PosePrior.load):
        with pytest.raises(UnsafeCheckpointError, match=name):
            loader(str(path))
        assert not marker.exists()
    with pytest.raises(dvo_convert.ConvertError, match=f"refused to load '{name}'"):
        dvo_convert.convert(str(path), str(tmp_path / "out.dvo"))
    assert not marker.exists() and not (tmp_path / "out.dvo").exists()


@pytest.mark.parametrize("payload,fmt", [("system", "zip"), ("path_touch", "legacy")])
def test_the_crafted_files_do_run_code_under_plain_torch_load(tmp_path, payload, fmt):
    """The control: what load_checkpoint refuses is a real attack."""
    path, marker, _ = craft(tmp_path, payload, fmt, "model")
    torch.load(path)
    assert marker.exists()


def test_codecs_encode_only_as_pickle_writes_bytes(tmp_path):
    class Rot13:
        def __reduce__(self):
            return codecs.encode, ("abc", "rot13")
    torch.save({"x": Rot13()}, tmp_path / "rot13.pth")
    with pytest.raises(UnsafeCheckpointError, match="_codecs.encode with encoding 'rot13'"):
        load_checkpoint(tmp_path / "rot13.pth")


def test_torchscript_archive_is_refused(tmp_path):
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(tmp_path / "ts.pt"))
    with pytest.raises(UnsafeCheckpointError, match="TorchScript archive") as e:
        load_checkpoint(tmp_path / "ts.pt")
    assert e.value.name is None


def test_allow_list_holds_no_code_runner():
    allowed = set(allowed_globals())
    modules = {g.rsplit(".", 1)[0] for g in allowed}
    assert modules <= {"collections", "argparse", "_codecs", "builtins", "__builtin__", "torch", "torch._utils",
                       "torch.nn.parameter", "torch.serialization", "torch.storage", "torch.cuda", "torch.sparse",
                       "torch.cuda.sparse", "numpy", "numpy.core.multiarray", "numpy._core.multiarray"}, modules
    assert {"argparse.Namespace", "collections.OrderedDict", "torch._utils._rebuild_tensor_v2",
            "torch._utils._rebuild_parameter", "numpy.core.multiarray._reconstruct", "numpy.ndarray",
            "numpy.dtype", "torch.float32", "torch.Size", "torch.device"} <= allowed
    for bad in ("builtins.eval", "builtins.exec", "builtins.getattr", "__builtin__.getattr", "builtins.__import__",
                "posix.system", "os.system", "subprocess.Popen", "torch.load", "torch.jit.load",
                "numpy.load", "copyreg._reconstructor", "functools.partial", "pathlib.Path"):
        assert bad not in allowed, bad


# ---- what the project reads still loads, as plain torch.load reads it ------------------------
def _same(a, b):
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict):
        return type(a) is type(b) and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, argparse.Namespace):
        return type(b) is argparse.Namespace and _same(vars(a), vars(b))
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("path", [ZOO_PTH] + sorted(os.path.join(PRIORS, f) for f in os.listdir(PRIORS)
                                                   if f.endswith(".pt")), ids=os.path.basename)
def test_bundled_files_load_as_torch_load_reads_them(path):
    assert _same(load_checkpoint(path), torch.load(path, map_location="cpu"))


@pytest.mark.parametrize("fmt", FORMATS)
def test_args_namespace_and_plain_values_load(tmp_path, fmt):
    ck = {"model": {"w": torch.arange(6.0).view(2, 3), "p": torch.nn.Parameter(torch.ones(2))},
          "args": argparse.Namespace(model="CroCoNet(enc_embed_dim=24)", lr=1e-4, betas=(0.9, 0.95), output_dir="out"),
          "misc": [1, 2.5, "s", b"\x00\xff", b"", None, True, {3, 4}, frozenset([5]), 1 + 2j, bytearray(b"ab")],
          "np": np.arange(5, dtype=np.uint32), "dtype": torch.float16, "size": torch.Size([2, 3]),
          "device": torch.device("cpu"), "half": torch.zeros(3, dtype=torch.bfloat16)}
    path = tmp_path / "ok.pth"
    torch.save(ck, path, _use_new_zipfile_serialization=FORMATS[fmt])
    got = load_checkpoint(path)
    assert _same(got, torch.load(path))
    assert isinstance(got["model"]["p"], torch.nn.Parameter)
    assert got["args"].model == "CroCoNet(enc_embed_dim=24)" and got["misc"][3] == b"\x00\xff"
    with open(path, "rb") as f:   # a file object works as a path does
        assert _same(load_checkpoint(io.BytesIO(f.read())), got)


def _official_sd():
    cfg = get_config("crocodvo-tiny", "dvo+dpt", enc_mlp_dim=96, dec_mlp_dim=96)
    return {k: v.clone() for k, v in randomize_for_tests(CroCoDVO(cfg), 5).state_dict().items()}


KW = dict(img_size=(80, 112), patch_size=16, enc_embed_dim=24, enc_depth=4, enc_num_heads=2, dec_embed_dim=24,
          dec_depth=4, dec_num_heads=3, mlp_ratio=4.0, pos_embed="cosine")


def _layouts():
    sd = _official_sd()
    call = "CroCoNet(" + ", ".join(f"{k}={v!r}" for k, v in KW.items()) + ")"
    return {"training": (_tiny_training_ckpt(), {}),
            "croco_kwargs": ({"model": sd, "croco_kwargs": dict(KW)}, {}),
            "args": ({"model": sd, "args": argparse.Namespace(model=call, lr=1e-4), "epoch": 3}, {}),
            "v1": ({"model": sd}, {"variant": "dvo+dpt"}),
            "bare": (sd, {"variant": "dvo+dpt"})}


def _dvo_content(path):
    """Everything in a .dvo file but the description (which names the source file)."""
    import dvo_format
    d = dvo_format.read_dvo(str(path))
    meta = {k: v for k, v in d.meta.items() if k != "description"}
    return (d.hparams, d.config_dict(), meta, list(d.tensors), [np.asarray(t).tobytes() for t in d.tensors.values()],
            d.preamble["file_size"])


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_layout_converts_from_a_file_as_from_memory(tmp_path, fmt):
    """Reading through the allow-list changes nothing: the .dvo made from the saved file holds
    what the one made from the object holds (v1 and bare, CroCo v1's ViT-B defaults, end in the
    same documented shape error for these tiny tensors)."""
    for layout, (ck, kw) in _layouts().items():
        path = tmp_path / f"{layout}.pth"
        torch.save(ck, path, _use_new_zipfile_serialization=FORMATS[fmt])
        outs = []
        for src, name in ((ck, f"{layout}-mem.dvo"), (str(path), f"{layout}-file.dvo")):
            try:
                res = dvo_convert.convert(src, str(tmp_path / name), **kw)
                assert res.layout == layout
                outs.append(_dvo_content(tmp_path / name))
            except dvo_convert.ConvertError as e:
                assert layout in ("v1", "bare") and "expects [196, 768]" in str(e), (layout, e)
                outs.append(str(e))
        assert outs[0] == outs[1], layout


# ---- the CLIs: exit 2, one line on stderr, nothing created --------------------------------
def _one_line_error(r, name):
    assert r.returncode == 2, (r.returncode, r.stdout[-1000:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert f"refused to load '{name}'" in r.stderr, r.stderr


@pytest.mark.parametrize("payload,fmt,where", [("system", "zip", "model"), ("path_touch", "legacy", "state_dict")])
def test_converter_cli_refuses_with_exit_2(tmp_path, payload, fmt, where):
    path, marker, name = craft(tmp_path, payload, fmt, where)
    r = subprocess.run([CONVERT, str(path), "-o", str(tmp_path / "x.dvo")], capture_output=True, text=True,
                       timeout=120)
    _one_line_error(r, name)
    assert r.stderr.startswith("dvo_convert: error: ")
    assert not marker.exists() and not (tmp_path / "x.dvo").exists()


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("safe_load")
    synthetic.generate_sequence(str(root / "data" / "seq0"), 6, 56, 40, seed=21, supersample=1)
    return root


def _train_cfg(out, data, **kw):
    base = dict(dataset="synthetic", data_root=str(data / "data"), model_config="crocodvo-tiny",
                img_width=112, img_height=80, batch_size=2, max_steps=1, lr=5e-4, ckpt_every=None,
                out_dir=str(out), strides=[1], seed=4, cache_frames=True, freeze_backbone=False)
    base.update(kw)
    return make_train_config("custom", **base)


TRAIN_ARGS = ["--dataset", "synthetic", "--config", "crocodvo-tiny", "--width", "112", "--height", "80",
              "--batch-size", "2", "--max-steps", "1", "--quiet", "--set", "ckpt_every=null"]


def test_train_cli_refuses_a_crafted_croco_checkpoint(tmp_path, tiny_data):
    path, marker, name = craft(tmp_path, "system", "zip", "model")
    r = subprocess.run(["/usr/bin/python3", os.path.join(SCRIPTS, "train.py"), *TRAIN_ARGS,
                        "--data-root", str(tiny_data / "data"), "--out", str(tmp_path / "run"),
                        "--croco-checkpoint", str(path)], capture_output=True, text=True, timeout=300)
    _one_line_error(r, name)
    assert r.stderr.startswith("train: error: ") and not marker.exists()


def test_train_cli_refuses_a_crafted_resume_checkpoint(tmp_path, tiny_data, capsys):
    import importlib.util
    spec = importlib.util.spec_from_file_location("train_cli", os.path.join(SCRIPTS, "train.py"))
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    # A real training checkpoint with the payload in its optimizer state.
    Trainer(_train_cfg(tmp_path / "run", tiny_data), quiet=True).train()
    ck = load_checkpoint(tmp_path / "run" / "checkpoint.pth")
    ck["optimizer"]["state"][0]["exp_avg"] = PathTouch(tmp_path / "marker")
    torch.save(ck, tmp_path / "run" / "checkpoint.pth", _use_new_zipfile_serialization=False)
    rc = cli.main([*TRAIN_ARGS, "--data-root", str(tiny_data / "data"), "--out", str(tmp_path / "run"),
                   "--resume", "auto"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("train: error: ") and "refused to load '__builtin__.getattr'" in err, err
    assert not (tmp_path / "marker").exists()


@pytest.mark.parametrize("field", ["croco_checkpoint", "init_checkpoint", "resume", "pose_prior"])
def test_trainer_raises_for_each_file_it_reads(tmp_path, tiny_data, field):
    path, marker, name = craft(tmp_path, "system", "legacy", "state_dict")
    with pytest.raises(UnsafeCheckpointError, match=name):
        Trainer(_train_cfg(tmp_path / "run", tiny_data, **{field: str(path)}), quiet=True)
    assert not marker.exists()


def test_prior_scripts_refuse_with_exit_2(tmp_path, tiny_data):
    path, marker, name = craft(tmp_path, "system", "zip", "top")
    good = os.path.join(PRIORS, sorted(f for f in os.listdir(PRIORS) if f.endswith(".pt"))[0])
    r = subprocess.run(["/usr/bin/python3", os.path.join(SCRIPTS, "merge_priors.py"), good, str(path),
                        "--out", str(tmp_path / "merged.pt")], capture_output=True, text=True, timeout=120)
    _one_line_error(r, name)
    assert "a pose prior may only hold" in r.stderr and not (tmp_path / "merged.pt").exists()
    r = subprocess.run(["/usr/bin/python3", os.path.join(SCRIPTS, "align_pairs.py"), "--data-root",
                        str(tiny_data / "data"), "--width", "28", "--height", "20", "--iters", "1",
                        "--steps-from", str(path), "--out", str(tmp_path / "prior.pt")],
                       capture_output=True, text=True, timeout=120)
    _one_line_error(r, name)
    assert not (tmp_path / "prior.pt").exists() and not marker.exists()
