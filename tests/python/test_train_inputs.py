"""The trainer on a user's own frames: image formats through the CLI, bad input stopping every
Python tool with one line and exit status 2, the warnings (a frozen random backbone, no motion
learnt without a pose prior), the learning-rate schedule on resume, and the `folder` preset.
Tiny images, 1-4 steps."""
import importlib.util
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch
from PIL import Image

from crocodvo import get_config, synthetic
from crocodvo.align import ground_truth_prior
from crocodvo.data import load_sequences
from crocodvo.errors import TrainingWarning, run_cli
from crocodvo.pretrain import CroCoPretrainNet, save_pretrain_checkpoint
from crocodvo.safe_load import load_checkpoint
from crocodvo.train import Trainer, lr_at, make_train_config

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PY = "/usr/bin/python3"


def _script(name):
    spec = importlib.util.spec_from_file_location(f"{name}_cli", os.path.join(ROOT, "scripts", f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    synthetic.generate_sequence(str(root / "data" / "seq0"), 6, 56, 40, seed=21, supersample=1)
    return root


def _jpeg_folder(d, n=4, size=(40, 32), intr="32 32 19.5 15.5 40 32\n", grey=False):
    d.mkdir(parents=True, exist_ok=True)
    yy, xx = np.mgrid[0:size[1], 0:size[0]]
    for i in range(n):
        img = (127 + 100 * np.sin(0.3 * (xx + 2 * i)) * np.cos(0.25 * yy)).astype(np.uint8)
        img = img if grey else np.stack([img, img[::-1], 255 - img], axis=2)
        Image.fromarray(img).save(d / f"{i:04d}.jpg", quality=92)
    if intr is not None:
        (d / "intrinsics.txt").write_text(intr)
    return d


def _cfg(tmp, data, **kw):
    base = dict(dataset="synthetic", data_root=str(data / "data"), model_config="crocodvo-tiny",
                img_width=112, img_height=80, batch_size=2, max_steps=2, lr=5e-4, log_every=1,
                ckpt_every=None, out_dir=str(tmp), strides=[1, 2], seed=4, cache_frames=True,
                freeze_backbone=False, pose_init="zero")
    base.update(kw)
    return make_train_config("custom", **base)


def _no_training_warnings(fn):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        out = fn()
    assert not [w for w in rec if issubclass(w.category, TrainingWarning)], [str(w.message) for w in rec]
    return out


# ---- formats through the trainer; the folder preset ---------------------------------------------
def test_jpeg_frames_train_with_the_folder_preset(tmp_path, capsys):
    d = _jpeg_folder(tmp_path / "frames", grey=True)
    cli = _script("train")
    assert cli.main(["--preset", "folder", "--print-config"]) == 0
    cfg = json.loads(capsys.readouterr().out)
    assert (cfg["dataset"], cfg["model_config"], cfg["img_width"], cfg["img_height"]) == ("folder", "crocodvo-small", 160, 128)
    assert cfg["freeze_backbone"] is False and cfg["resume_schedule"] == "original"
    rc = cli.main(["--preset", "folder", "--data-root", str(d), "--max-steps", "1", "--batch-size", "2",
                   "--out", str(tmp_path / "run"), "--quiet"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["step"] == 1
    ck = load_checkpoint(tmp_path / "run" / "checkpoint.pth")
    assert ck["train_config"]["preset"] == "folder" and ck["step"] == 1


# ---- bad input: one line, exit status 2 -----------------------------------------------------------
def _png_bytes():
    from crocodvo import pngio
    return pngio.encode_png(np.random.default_rng(3).integers(0, 256, (32, 40, 3), dtype=np.uint8))


def _bad_inputs(tmp_path):
    good = tmp_path / "good"
    _jpeg_folder(good)
    cases = {}
    for name, mutate, needle in [
        ("empty", lambda d: (d / "0002.jpg").write_bytes(b""), "0002.jpg: empty file (0 bytes)"),
        ("garbage", lambda d: (d / "0002.jpg").write_bytes(b"GIF? no, garbage" * 8), "0002.jpg: not an image"),
        # a body cut short: the header reads, the training's decoding of the frame fails
        ("truncated", lambda d: (d / "0002.jpg").write_bytes((d / "0001.jpg").read_bytes()[:-200]),
         "0002.jpg: truncated or corrupt JPEG image"),
        ("truncated_png", lambda d: (d / "0003.png").write_bytes(_png_bytes()[:-300]),
         "0003.png: truncated or corrupt PNG image"),
        ("header_cut_png", lambda d: (d / "0003.png").write_bytes(_png_bytes()[:40]),
         "0003.png: a PNG signature but a truncated or corrupt header"),
        ("garbage_png", lambda d: (d / "0003.png").write_bytes(bytes(range(256)) * 2), "0003.png: not an image"),
        ("xml", lambda d: (d / "intrinsics.txt").write_text('<?xml version="1.0"?>\n<opencv_storage/>\n'),
         "intrinsics.txt: line 1: '<?xml' is not a number"),
        ("normalised", lambda d: (d / "intrinsics.txt").write_text("0.86, 0.86, 0.5, 0.5\n"),
         "intrinsics.txt: line 1: fx = 0.86 is below 10 pixels"),
        ("mixed", lambda d: Image.fromarray(np.zeros((64, 80, 3), np.uint8)).save(d / "0009.png"),
         "0009.png is 80x64"),
    ]:
        d = tmp_path / name
        _jpeg_folder(d)
        mutate(d)
        cases[name] = (d, needle)
    return cases


def test_train_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    cli = _script("train")
    common = ["--dataset", "folder", "--config", "crocodvo-tiny", "--width", "64", "--height", "48",
              "--batch-size", "2", "--max-steps", "3", "--quiet", "--set", "ckpt_every=null", "--full-finetune"]
    # (3 steps of 2 pairs: every frame of the 4-5-frame folders is decoded in the first epoch)
    for name, (d, needle) in _bad_inputs(tmp_path).items():
        rc = cli.main(common + ["--data-root", str(d), "--out", str(tmp_path / f"run_{name}")])
        err = capsys.readouterr().err.strip()
        assert rc == 2, (name, err)
        assert len(err.splitlines()) == 1 and err.startswith("train: error: ") and needle in err, (name, err)
    # --resize-frames accepts the mixed folder once the intrinsics say their resolution
    d, _ = _bad_inputs(tmp_path / "again")["mixed"]
    (d / "intrinsics.txt").write_text("64 64 39.5 31.5 80 64\n")
    assert cli.main(common + ["--data-root", str(d), "--out", str(tmp_path / "mixed_ok"), "--resize-frames"]) == 0
    capsys.readouterr()
    rc = cli.main(common + ["--data-root", str(tmp_path / "good"), "--out", str(tmp_path / "x"),
                            "--intrinsics", "0.8", "0.8", "0.5", "0.5"])
    assert rc == 2 and "--intrinsics: fx = 0.8 is below 10 pixels" in capsys.readouterr().err
    rc = cli.main(common + ["--data-root", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")])
    assert rc == 2 and "nowhere: no such folder" in capsys.readouterr().err


def test_cli_processes_exit_2_without_traceback(tmp_path):
    """Real processes: scripts/train.py and scripts/align_pairs.py on a folder with a garbage frame."""
    d = _jpeg_folder(tmp_path / "frames")
    (d / "0001.jpg").write_bytes(b"\x00" * 64)
    for args in ([os.path.join(ROOT, "scripts", "train.py"), "--preset", "folder", "--data-root", str(d),
                  "--out", str(tmp_path / "run")],
                 [os.path.join(ROOT, "scripts", "align_pairs.py"), "--dataset", "folder", "--data-root", str(d),
                  "--out", str(tmp_path / "prior.pt")]):
        r = subprocess.run([PY] + args, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert f"{d / '0001.jpg'}: not an image" in r.stderr


def test_other_python_tools_exit_2_on_bad_input(tmp_path, rooms, capsys):
    bad = tmp_path / "bad"
    _jpeg_folder(bad)
    (bad / "0000.jpg").write_bytes(b"")
    assert run_cli("align_pairs", _script("align_pairs").main,
                   ["--dataset", "folder", "--data-root", str(bad), "--out", str(tmp_path / "p.pt")]) == 2
    assert "0000.jpg: empty file" in capsys.readouterr().err
    Trainer(_cfg(tmp_path / "run", rooms, max_steps=1), quiet=True).train()
    ck = str(tmp_path / "run" / "checkpoint.pth")
    assert run_cli("eval_model", _script("eval_model").main,
                   ["--checkpoint", ck, "--sequence", str(bad), "--dataset", "folder"]) == 2
    assert "0000.jpg: empty file" in capsys.readouterr().err
    assert run_cli("pretrain", _script("pretrain").main,
                   ["--data-root", str(bad), "--dataset", "folder", "--config", "crocodvo-tiny", "-o",
                    str(tmp_path / "c.pth"), "--steps", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pretrain: error: ") and "0000.jpg: empty file" in err and len(err.splitlines()) == 1


# ---- warnings ---------------------------------------------------------------------------------
def test_frozen_random_backbone_warns(tmp_path, rooms):
    with pytest.warns(TrainingWarning, match=r"no CroCo checkpoint is loaded.* only [\d,]+ of [\d,]+ parameters train"):
        Trainer(_cfg(tmp_path / "a", rooms, variant="dvo+dpt+ad", freeze_backbone=None), quiet=True)
    # The gibson preset shrunk to crocodvo-small: 151k of 455k parameters would train.
    with pytest.warns(TrainingWarning, match="only 151,187 of 455,219 parameters train"):
        Trainer(make_train_config("gibson", model_config="crocodvo-small", data_root=str(rooms / "data"),
                                  dataset="synthetic", out_dir=str(tmp_path / "g"), batch_size=2), quiet=True)
    # Controls: every weight trained, or a CroCo backbone loaded (adapters on pretrained weights).
    _no_training_warnings(lambda: Trainer(_cfg(tmp_path / "b", rooms, variant="dvo+dpt+ad",
                                                freeze_backbone=False), quiet=True))
    torch.manual_seed(9)
    net = CroCoPretrainNet(get_config("crocodvo-tiny", "dvo+dpt", enc_mlp_dim=48, dec_mlp_dim=48))
    save_pretrain_checkpoint(str(tmp_path / "croco.pth"), net)
    tr = _no_training_warnings(lambda: Trainer(_cfg(tmp_path / "c", rooms, variant="dvo+dpt+ad", freeze_backbone=None,
                                                    croco_checkpoint=str(tmp_path / "croco.pth")), quiet=True))
    assert not tr.model.enc_blocks[0].attn.qkv.weight.requires_grad  # frozen, but pretrained


def _force_true_pose(tr):
    """The network's pose replaced by the ground truth (the loss warps with the right motion)."""
    step, fwd = tr.train_step, tr.pair.forward
    state = {}

    def train_step(batch):
        state["T"] = batch["pose_prev_cur"].float()
        return step(batch)

    def forward(cur, prev):
        oc, op = fwd(cur, prev)
        return oc._replace(pose=state["T"]), op._replace(pose=torch.linalg.inv(state["T"]))

    tr.train_step, tr.pair.forward = train_step, forward
    return tr


def test_no_motion_warning_and_its_controls(tmp_path, rooms):
    # stride 3: on these 56x40 rooms the true motion's warp has 0.65x the identity's error
    kw = dict(max_steps=2, motion_check_steps=2, depth_init=3.0, strides=[3])
    tr = Trainer(_cfg(tmp_path / "a", rooms, **kw), quiet=True)
    with pytest.warns(TrainingWarning, match=r"the pose learns no motion: .* the photometric error is [\d.]+x that of "
                                             r"the identity warp.*--pose-prior"):
        tr.train()
    assert tr.motion_check_ratio >= 0.8
    recs = [json.loads(l) for l in open(tmp_path / "a" / "metrics.jsonl")]
    assert all("photometric_identity" in r for r in recs)
    # Control 1: the same run with a warp that explains the motion stays well below the threshold.
    tr = _force_true_pose(Trainer(_cfg(tmp_path / "b", rooms, **kw), quiet=True))
    _no_training_warnings(tr.train)
    assert tr.motion_check_ratio < 0.8
    # Control 2: with a pose prior the loss warps with the prior's pose: no check, no warning.
    seqs = load_sequences("synthetic", str(rooms / "data"))
    torch.save(ground_truth_prior(seqs), tmp_path / "gt.pt")
    tr = Trainer(_cfg(tmp_path / "c", rooms, pose_prior=str(tmp_path / "gt.pt"), **kw), quiet=True)
    _no_training_warnings(tr.train)
    assert tr.motion_check_ratio is None
    # Control 3: a run shorter than the window is not judged.
    tr = Trainer(_cfg(tmp_path / "d", rooms, max_steps=1, motion_check_steps=2), quiet=True)
    _no_training_warnings(tr.train)
    assert tr.motion_check_ratio is None


# ---- the learning-rate schedule on resume ----------------------------------------------------
def test_resume_keeps_the_original_schedule_unless_told_to_stretch(tmp_path, rooms):
    kw = dict(lr=1e-3, lr_schedule="cosine", warmup_steps=0, min_lr_ratio=0.1)
    for mode in ("original", "stretch"):
        out = tmp_path / mode
        Trainer(_cfg(out, rooms, max_steps=2, **kw), quiet=True).train()
        resumed = Trainer(_cfg(out, rooms, max_steps=4, resume="auto", resume_schedule=mode, **kw), quiet=True)
        assert resumed.step == 2
        resumed.train()
        lrs = [json.loads(l)["lr"] for l in open(out / "metrics.jsonl")]
        t = resumed.tcfg
        assert lrs[:2] == [pytest.approx(lr_at(t, s, 2)) for s in (0, 1)]  # the first run: 2 steps
        schedule = 2 if mode == "original" else 4
        assert lrs[2:] == [pytest.approx(lr_at(t, s, schedule)) for s in (2, 3)]
        assert load_checkpoint(out / "checkpoint.pth")["schedule_steps"] == schedule
    # original: the two extra steps run at the cosine's floor; stretch: the lr jumps back up
    orig = [json.loads(l)["lr"] for l in open(tmp_path / "original" / "metrics.jsonl")]
    stre = [json.loads(l)["lr"] for l in open(tmp_path / "stretch" / "metrics.jsonl")]
    assert orig[2:] == [pytest.approx(1e-4)] * 2
    assert stre[2] == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5 * (1 + np.cos(np.pi * 0.5)))) and stre[2] > orig[2]
    # A checkpoint written before the length was saved: its train_config's max_steps.
    ck = load_checkpoint(tmp_path / "original" / "checkpoint.pth")
    del ck["schedule_steps"]
    ck["train_config"]["max_steps"] = 3
    torch.save(ck, tmp_path / "old.pth")
    tr = Trainer(_cfg(tmp_path / "o", rooms, max_steps=6, resume=str(tmp_path / "old.pth"), **kw), quiet=True)
    assert tr.schedule_steps == 3 and tr.total_steps == 6
    with pytest.raises(ValueError, match="resume_schedule"):
        Trainer(_cfg(tmp_path / "bad", rooms, resume_schedule="restart"), quiet=True)
