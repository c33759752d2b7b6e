"""The trainer (crocodvo.train), its presets, checkpoints, resume, and the evaluation metrics."""
import json
import math
import os

import numpy as np
import pytest
import torch

from crocodvo import CroCoDVO, get_config, model_from_training_checkpoint, synthetic
from crocodvo.data import PairDataset, load_tum_sequence
from crocodvo.eval_metrics import (ate, best_constant_abs_rel, chain_relative_poses,
                                   median_scaled_depth_metrics, umeyama_sim3)
from crocodvo.pretrain import CroCoPretrainNet, save_pretrain_checkpoint
from crocodvo.safe_load import load_checkpoint
from crocodvo.train import PRESETS, Trainer, blur_sigma_at, lr_at, make_train_config

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_paper_presets():
    want = {"nyuv2": (50, 12, 1e-4, 320, 256), "tum": (50, 8, 1e-4, 320, 256), "bonn": (50, 8, 1e-4, 320, 256),
            "kitti": (25, 4, 1e-5, 832, 256), "gibson": (25, 4, 1e-4, 320, 256), "ddad": (25, 4, 1e-4, 640, 384)}
    for name, (ep, bs, lr, w, h) in want.items():
        t = make_train_config(name)
        assert (t.epochs, t.batch_size, t.lr, t.img_width, t.img_height) == (ep, bs, lr, w, h), name
        assert t.model_config == "crocodvo-base" and t.variant == "dvo+dpt+ad"
        assert (t.geometry_weight, t.smoothness_weight, t.ssim_weight) == (0.5, 0.1, 0.85)
    assert make_train_config("kitti").max_depth == 80.0 and make_train_config("ddad").max_depth == 200.0
    assert make_train_config("bonn").max_depth == 10.0
    assert make_train_config("synthetic-small").model_config == "crocodvo-small"
    assert make_train_config("tum", lr=3e-4, batch_size=None).lr == 3e-4
    with pytest.raises(ValueError, match="unknown train config"):
        make_train_config("tum", bogus=1)
    with pytest.raises(ValueError, match="unknown preset"):
        make_train_config("imagenet")


def test_lr_schedules():
    t = make_train_config("custom", lr=1.0, warmup_steps=10, lr_schedule="cosine", min_lr_ratio=0.1)
    assert lr_at(t, 0, 110) == pytest.approx(0.1) and lr_at(t, 10, 110) == pytest.approx(1.0)
    assert lr_at(t, 60, 110) == pytest.approx(0.55) and lr_at(t, 110, 110) == pytest.approx(0.1)
    assert lr_at(make_train_config("tum"), 1000, 2000) == 1e-4


def test_photometric_blur_schedule():
    assert blur_sigma_at(make_train_config("tum"), 0) == 0.0  # the paper's loss: no blur
    t = make_train_config("custom", photo_blur_sigma=4.0, photo_blur_steps=100)
    assert [blur_sigma_at(t, s) for s in (0, 25, 100, 500)] == [4.0, 3.0, 0.0, 0.0]
    assert blur_sigma_at(make_train_config("custom", photo_blur_sigma=2.0), 10 ** 6) == 2.0


# ---- evaluation metrics ----
def test_median_scaling_makes_depth_metrics_scale_free():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 5, (10, 12))
    m1 = median_scaled_depth_metrics([gt * 3.7], [gt])
    assert m1["abs_rel"] < 1e-12 and m1["a1"] == 1.0 and m1["median_scale_mean"] == pytest.approx(1 / 3.7)
    noisy = gt * rng.uniform(0.9, 1.1, gt.shape)
    assert median_scaled_depth_metrics([noisy * 10], [gt])["abs_rel"] == pytest.approx(
        median_scaled_depth_metrics([noisy], [gt])["abs_rel"])
    c = best_constant_abs_rel([gt])
    flat = median_scaled_depth_metrics([np.ones_like(gt)], [gt])["abs_rel"]
    assert c["abs_rel_median_constant"] == pytest.approx(flat)
    assert c["abs_rel_best_constant"] <= c["abs_rel_median_constant"] + 1e-12


def test_sim3_alignment_and_ate():
    rng = np.random.default_rng(1)
    gt = np.cumsum(rng.normal(size=(30, 3)) * 0.1, axis=0)
    a = 0.4
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    pred = (0.3 * (R @ gt.T)).T + np.array([1.0, -2.0, 0.5])
    s, R2, t = umeyama_sim3(pred, gt)
    assert s == pytest.approx(1 / 0.3) and np.allclose(R2, R.T, atol=1e-9)
    assert ate(pred, gt)["ate_rmse"] < 1e-9
    zero = ate(np.zeros_like(gt), gt)["ate_rmse"]
    assert zero == pytest.approx(np.sqrt(((gt - gt.mean(0)) ** 2).sum(1).mean()))


def test_constant_motion_baseline():
    from crocodvo.eval_metrics import constant_motion_ate
    from crocodvo.geometry import pose6_to_matrix
    step = pose6_to_matrix(torch.tensor([[0.0, 0.02, 0.01, 0.03, 0.0, 0.1]], dtype=torch.float64))[0].numpy()
    steady = chain_relative_poses([step] * 20)
    assert constant_motion_ate(steady) < 1e-9  # a constant velocity is its own best constant
    rng = np.random.default_rng(4)
    six = torch.from_numpy(rng.normal(size=(20, 6)) * [0.03, 0.03, 0.03, 0.05, 0.05, 0.05])
    wander = chain_relative_poses(list(pose6_to_matrix(six).numpy()))
    base = constant_motion_ate(wander)
    # Sim(3) alignment may scale a path to a point, so no path scores worse than zero motion.
    assert 0.01 < base <= ate(np.zeros((21, 3)), wander[:, :3, 3])["ate_rmse"] + 1e-12


def test_chain_relative_poses():
    step = np.eye(4)
    step[:3, 3] = [0.0, 0.0, 0.1]
    P = chain_relative_poses([step] * 3)
    assert P.shape == (4, 4, 4) and np.allclose(P[3, :3, 3], [0, 0, 0.3])


# ---- the trainer on a tiny sequence ----
@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("trainer")
    synthetic.generate_sequence(str(root / "data" / "seq0"), 6, 56, 40, seed=21, supersample=1)
    synthetic.generate_sequence(str(root / "val" / "seq1"), 4, 56, 40, seed=22, supersample=1)
    return root


def _cfg(tmp, data, **kw):
    base = dict(dataset="synthetic", data_root=str(data / "data"), model_config="crocodvo-tiny",
                img_width=112, img_height=80, batch_size=2, max_steps=2, lr=5e-4, log_every=1,
                ckpt_every=None, out_dir=str(tmp), strides=[1, 2], seed=4, cache_frames=True,
                freeze_backbone=False, pose_init="zero")
    base.update(kw)
    return make_train_config("custom", **base)


def test_train_checkpoint_metrics_and_eval_hook(tmp_path, tiny_data):
    tcfg = _cfg(tmp_path, tiny_data, eval_root=str(tiny_data / "val"), eval_every=1)
    res = Trainer(tcfg, quiet=True).train()
    assert res["step"] == 2
    recs = [json.loads(l) for l in open(tmp_path / "metrics.jsonl")]
    train = [r for r in recs if r["type"] == "train"]
    evals = [r for r in recs if r["type"] == "eval"]
    assert [r["step"] for r in train] == [1, 2] and [r["step"] for r in evals] == [0, 1, 2]
    for k in ("loss", "photometric", "geometric", "smoothness", "lr", "pairs_per_s"):
        assert math.isfinite(train[-1][k])
    for k in ("abs_rel", "a1", "ate_rmse", "ate_rmse_zero_motion", "abs_rel_best_constant"):
        assert math.isfinite(evals[-1][k])
    ck = load_checkpoint(tmp_path / "checkpoint.pth")
    assert {"model", "dvo_config", "optimizer", "step", "rng", "train_config"} <= set(ck)
    model = model_from_training_checkpoint(tmp_path / "checkpoint.pth")
    assert model.cfg.variant == "dvo+dpt+ad" and model.cfg.max_depth == 10.0
    assert json.load(open(tmp_path / "train_config.json"))["max_steps"] == 2


def test_blurred_loss_changes_the_step_and_is_logged(tmp_path, tiny_data):
    def last_train_record(out):
        return [json.loads(l) for l in open(out / "metrics.jsonl") if '"train"' in l][-1]

    Trainer(_cfg(tmp_path / "a", tiny_data, max_steps=1), quiet=True).train()
    Trainer(_cfg(tmp_path / "b", tiny_data, max_steps=1, photo_blur_sigma=3.0, photo_blur_steps=10),
            quiet=True).train()
    sharp, blurred = last_train_record(tmp_path / "a"), last_train_record(tmp_path / "b")
    assert sharp["blur_sigma"] == 0.0 and blurred["blur_sigma"] == 3.0
    # Same seed and data: only the blur differs, and it lowers the photometric error of the pair.
    assert blurred["photometric"] < sharp["photometric"]


def test_resume_is_bit_identical(tmp_path, tiny_data):
    straight = Trainer(_cfg(tmp_path / "a", tiny_data, max_steps=2), quiet=True)
    straight.train()
    first = Trainer(_cfg(tmp_path / "b", tiny_data, max_steps=2), quiet=True)
    first.total_steps = 1  # stop half-way (mid-epoch: 9 pairs, 4 steps per epoch)
    first.train()
    resumed = Trainer(_cfg(tmp_path / "b", tiny_data, max_steps=2, resume="auto"), quiet=True)
    assert resumed.step == 1
    resumed.train()
    a, b = straight.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    la = [json.loads(l)["loss"] for l in open(tmp_path / "a" / "metrics.jsonl")]
    lb = [json.loads(l)["loss"] for l in open(tmp_path / "b" / "metrics.jsonl")]
    assert la == lb


def test_weight_average_follows_its_decay_and_is_what_is_saved(tmp_path, tiny_data):
    tr = Trainer(_cfg(tmp_path, tiny_data, max_steps=3, ema_decay=0.5), quiet=True)
    start = {k: v.clone() for k, v in tr.model.state_dict().items()}
    snapshots, step = [], tr.train_step
    tr.train_step = lambda batch: (step(batch), snapshots.append(
        {k: v.clone() for k, v in tr.model.state_dict().items()}))[0]
    tr.train()
    # After step s (0-based) the decay is min(0.5, (1 + s) / (10 + s)): 0.1, 2/11, 3/12.
    want = start
    for s, trained in enumerate(snapshots):
        d = min(0.5, (1.0 + s) / (10.0 + s))
        want = {k: d * want[k] + (1 - d) * trained[k] if trained[k].dtype.is_floating_point else trained[k]
                for k in trained}
    got = tr.ema_model.state_dict()
    name = "enc_blocks.0.attn.qkv.weight"
    assert not torch.equal(got[name], snapshots[-1][name])
    for k in want:
        assert torch.allclose(got[k], want[k], rtol=1e-5, atol=1e-7), k
    ck = load_checkpoint(tmp_path / "checkpoint.pth")
    assert all(torch.equal(ck["model"][k], got[k]) for k in got)
    assert all(torch.equal(ck["train_weights"][k], snapshots[-1][k]) for k in got)
    with pytest.raises(ValueError, match="ema_decay"):
        Trainer(_cfg(tmp_path / "bad", tiny_data, ema_decay=1.0), quiet=True)


def test_resume_with_weight_average_is_bit_identical(tmp_path, tiny_data):
    straight = Trainer(_cfg(tmp_path / "a", tiny_data, max_steps=2, ema_decay=0.9), quiet=True)
    straight.train()
    first = Trainer(_cfg(tmp_path / "b", tiny_data, max_steps=2, ema_decay=0.9), quiet=True)
    first.total_steps = 1
    first.train()
    resumed = Trainer(_cfg(tmp_path / "b", tiny_data, max_steps=2, ema_decay=0.9, resume="auto"), quiet=True)
    resumed.train()
    for a, b in ((straight.model, resumed.model), (straight.ema_model, resumed.ema_model)):
        sa, sb = a.state_dict(), b.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
    # A checkpoint without trained weights beside its average cannot resume an averaged run.
    Trainer(_cfg(tmp_path / "c", tiny_data, max_steps=1), quiet=True).train()
    with pytest.raises(ValueError, match="without ema_decay"):
        Trainer(_cfg(tmp_path / "c", tiny_data, max_steps=2, ema_decay=0.9, resume="auto"), quiet=True)


def test_adapter_variant_trains_only_adapters_and_heads(tmp_path, tiny_data):
    from crocodvo.errors import TrainingWarning
    with pytest.warns(TrainingWarning, match="the frozen backbone is random"):  # no CroCo checkpoint here
        tr = Trainer(_cfg(tmp_path, tiny_data, variant="dvo+dpt+ad", freeze_backbone=None), quiet=True)
    before = {k: v.clone() for k, v in tr.model.state_dict().items()}
    tr.train()
    after = tr.model.state_dict()
    for name, _ in tr.model.named_parameters():
        moved = not torch.equal(before[name], after[name])
        trainable = name.startswith(("depth_head.", "pose_head.")) or ".adapter." in name
        if not trainable:
            assert not moved, name
    assert not torch.equal(before["enc_blocks.0.adapter.up_proj.weight"], after["enc_blocks.0.adapter.up_proj.weight"])


def test_init_from_croco_checkpoint(tmp_path, tiny_data):
    torch.manual_seed(9)
    net = CroCoPretrainNet(get_config("crocodvo-tiny", "dvo+dpt", enc_mlp_dim=48, dec_mlp_dim=48))
    save_pretrain_checkpoint(str(tmp_path / "croco.pth"), net)
    tcfg = _cfg(tmp_path, tiny_data, croco_checkpoint=str(tmp_path / "croco.pth"), max_steps=1,
                model_overrides={"adapter_dim": 5})
    tr = Trainer(tcfg, quiet=True)
    assert torch.equal(tr.model.dec_blocks[2].cross_attn.projk.weight, net.dec_blocks[2].cross_attn.projk.weight)
    assert tr.cfg.enc_mlp_dim == 48 and tr.cfg.adapter_dim == 5
    # The heads keep the named config's sizes: a CroCo file carries only the backbone.
    tiny = get_config("crocodvo-tiny", "dvo+dpt")
    assert (tr.cfg.dpt_layer_dims, tr.cfg.dpt_feature_dim, tr.cfg.dpt_last_dim, tr.cfg.pose_hidden_dim) == \
        (tiny.dpt_layer_dims, tiny.dpt_feature_dim, tiny.dpt_last_dim, tiny.pose_hidden_dim)


def _train_cli():
    import importlib.util
    spec = importlib.util.spec_from_file_location("train_cli", os.path.join(ROOT, "scripts", "train.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cli_print_config_and_run(tmp_path, tiny_data, capsys):
    cli = _train_cli()
    assert cli.main(["--preset", "kitti", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["lr"] == 1e-5
    assert cli.main(["--preset", "tum", "--set", "bogus=1"]) == 2
    capsys.readouterr()
    rc = cli.main(["--dataset", "synthetic", "--data-root", str(tiny_data / "data"), "--config", "crocodvo-tiny",
                   "--width", "112", "--height", "80", "--batch-size", "2", "--max-steps", "1",
                   "--out", str(tmp_path), "--quiet", "--set", "ckpt_every=null", "--variant", "dvo"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["step"] == 1
    assert model_from_training_checkpoint(tmp_path / "checkpoint.pth").cfg.depth_head == "linear"


def test_eval_model_over_several_sequences(tmp_path, tiny_data):
    # scripts/eval_model.py with two sequences: each report is the one-sequence report, and the
    # summary is their mean (ratios averaged per sequence, not ratios of means).
    import importlib.util
    spec = importlib.util.spec_from_file_location("eval_model", os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "scripts", "eval_model.py"))
    em = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(em)
    Trainer(_cfg(tmp_path, tiny_data, max_steps=1), quiet=True).train()
    ck = str(tmp_path / "checkpoint.pth")
    seqs = [str(tiny_data / "val" / "seq1"), str(tiny_data / "data" / "seq0")]
    out = tmp_path / "report.json"
    assert em.main(["--checkpoint", ck, "--sequence", *seqs, "--untrained", "--json", str(out)]) == 0
    rep = json.load(open(out))
    singles = [em.evaluate(ck, s, untrained=True) for s in seqs]
    assert [r["trained"]["abs_rel"] for r in rep["sequences"]] == [r["trained"]["abs_rel"] for r in singles]
    s = rep["summary"]
    a = [r["trained"]["abs_rel"] for r in singles]
    c = [r["baselines"]["abs_rel_best_constant"] for r in singles]
    u = [r["untrained"]["abs_rel"] for r in singles]
    assert a[0] != a[1] and s["sequences"] == 2
    assert s["abs_rel"] == pytest.approx((a[0] + a[1]) / 2, rel=1e-12)
    assert s["abs_rel_over_best_constant"] == pytest.approx((a[0] / c[0] + a[1] / c[1]) / 2, rel=1e-12)
    assert s["abs_rel_over_untrained"] == pytest.approx((a[0] / u[0] + a[1] / u[1]) / 2, rel=1e-12)
    assert s["ate_rmse"] == pytest.approx(sum(r["trained"]["ate_rmse"] for r in singles) / 2, rel=1e-12)


def test_mirror_augmentation_changes_the_step_and_resumes_bit_identically(tmp_path, tiny_data):
    def losses(out):
        return [json.loads(l)["loss"] for l in open(out / "metrics.jsonl") if '"train"' in l]

    Trainer(_cfg(tmp_path / "plain", tiny_data, max_steps=1), quiet=True).train()
    Trainer(_cfg(tmp_path / "mirrored", tiny_data, max_steps=1, mirror_prob=1.0), quiet=True).train()
    assert losses(tmp_path / "plain")[0] != losses(tmp_path / "mirrored")[0]
    # The draw depends on (seed, step, rank) only: a run stopped and resumed mirrors what the
    # straight run mirrored.
    straight = Trainer(_cfg(tmp_path / "a", tiny_data, mirror_prob=0.5), quiet=True)
    straight.train()
    first = Trainer(_cfg(tmp_path / "b", tiny_data, mirror_prob=0.5), quiet=True)
    first.total_steps = 1
    first.train()
    resumed = Trainer(_cfg(tmp_path / "b", tiny_data, mirror_prob=0.5, resume="auto"), quiet=True)
    resumed.train()
    a, b = straight.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert losses(tmp_path / "a") == losses(tmp_path / "b")
    with pytest.raises(ValueError, match="mirror_prob"):
        Trainer(_cfg(tmp_path / "bad", tiny_data, mirror_prob=1.5), quiet=True)
