"""The pose bootstrap (crocodvo.align): axis-angle inverse, composition of consecutive poses,
direct alignment recovering a known motion, and the trainer's use of a prior."""
import json
import math

import pytest
import torch

from crocodvo import synthetic
from crocodvo.align import PRIOR_FORMAT, PosePrior, align_pairs, align_sequences, pose_prior_loss
from crocodvo.data import load_tum_root
from crocodvo.geometry import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_pose6, pose6_to_matrix
from crocodvo.losses import gaussian_blur
from crocodvo.train import Trainer, make_train_config
from crocodvo.warp import inverse_warp


def test_axis_angle_round_trip():
    g = torch.Generator().manual_seed(3)
    axis = torch.nn.functional.normalize(torch.randn(200, 3, generator=g, dtype=torch.float64), dim=1)
    angle = torch.cat([torch.rand(100, generator=g, dtype=torch.float64) * 3.1,
                       10 ** -torch.rand(100, generator=g, dtype=torch.float64).mul(8)])
    r = axis * angle[:, None]
    back = matrix_to_axis_angle(axis_angle_to_matrix(r))
    assert torch.allclose(back, r, atol=1e-9, rtol=1e-7)
    T = pose6_to_matrix(torch.cat([r, torch.randn(200, 3, generator=g, dtype=torch.float64)], 1))
    assert torch.allclose(pose6_to_matrix(matrix_to_pose6(T)), T, atol=1e-9)


def _random_prior(n=6, name="seqA"):
    g = torch.Generator().manual_seed(5)
    six = torch.cat([0.05 * torch.randn(n, 3, generator=g), 0.1 * torch.randn(n, 3, generator=g)], 1)
    return {"format": PRIOR_FORMAT, "depth": 2.0, "size": [8, 8], "iters": 1,
            "keys": [(name, i, i + 1) for i in range(n)], "T_prev_cur": pose6_to_matrix(six)}


def test_prior_composes_consecutive_poses_and_rejects_bad_content():
    c = _random_prior()
    prior = PosePrior(c)
    T = c["T_prev_cur"].double()
    assert torch.allclose(prior.lookup("seqA", 1, 4), (T[1] @ T[2] @ T[3]).float(), atol=1e-6)
    assert torch.allclose(prior.lookup("seqA", 2, 3), T[2].float())
    batch = prior.lookup_batch(["other", "seqA"], torch.tensor([[1, 0, 2], [1, 3, 4]]))
    assert torch.allclose(batch[0], (T[0] @ T[1]).float(), atol=1e-6) and torch.allclose(batch[1], T[3].float())
    with pytest.raises(KeyError, match="frames 6->7"):
        prior.lookup("seqA", 5, 7)
    with pytest.raises(ValueError, match="not a pose prior"):
        PosePrior(dict(c, format="something else"))
    with pytest.raises(ValueError, match="not between consecutive frames"):
        PosePrior(dict(c, keys=[("seqA", 0, 2)] + c["keys"][1:]))


def test_prior_loss_is_zero_at_the_prior_and_scaled_by_its_magnitude():
    prior = PosePrior(_random_prior())
    T = prior.lookup_batch(["seqA"], torch.tensor([[0, 0, 1], [0, 2, 5]]))
    fwd, bwd = matrix_to_pose6(T), matrix_to_pose6(torch.linalg.inv(T))
    assert float(pose_prior_loss(fwd, bwd, T, prior)) < 1e-6
    # Zero motion predicted: each of the four terms is |target| / typical magnitude.
    zero = torch.zeros_like(fwd)
    expect = 0.25 * sum(float(p[:, sl].abs().mean()) / s for p in (fwd, bwd)
                        for sl, s in ((slice(0, 3), prior.rot_scale), (slice(3, 6), prior.trans_scale)))
    assert math.isclose(float(pose_prior_loss(zero, zero, T, prior)), expect, rel_tol=1e-5)


def test_direct_alignment_recovers_a_known_motion():
    # A smooth random texture on a plane at the constant depth, seen after a known motion.
    g = torch.Generator().manual_seed(11)
    h, w, depth = 80, 96, 3.0
    prev = gaussian_blur(torch.rand(1, 3, h, w, generator=g), 1.5)
    prev = (prev - prev.min()) / (prev.max() - prev.min())
    K = torch.tensor([[80.0, 0, (w - 1) / 2], [0, 80.0, (h - 1) / 2], [0, 0, 1]])[None]
    truth = pose6_to_matrix(torch.tensor([[0.01, 0.03, -0.005, 0.0, 0.0, 0.12]]))
    flat = torch.full((1, 1, h, w), depth)
    cur = inverse_warp(prev, flat, flat, truth, K).image
    found = align_pairs(cur, prev, K, depth, iters=150)
    rot_truth, rot_found = matrix_to_axis_angle(truth[:, :3, :3]), matrix_to_axis_angle(found[:, :3, :3])
    assert float((rot_found - rot_truth).norm()) < 0.15 * float(rot_truth.norm())
    assert float((found[:, :3, 3] - truth[:, :3, 3]).norm()) < 0.15 * float(truth[:, :3, 3].norm())


@pytest.fixture(scope="module")
def prior_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("prior")
    synthetic.generate_sequence(str(root / "data" / "seq0"), 5, 56, 40, seed=31, supersample=1)
    content = align_sequences(load_tum_root(str(root / "data")), 28, 20, depth=2.0, iters=3,
                              log=lambda m: None)
    torch.save(content, root / "prior.pt")
    return root


def _cfg(out, data, **kw):
    base = dict(dataset="synthetic", data_root=str(data / "data"), model_config="crocodvo-tiny",
                img_width=112, img_height=80, batch_size=2, max_steps=2, lr=5e-4, log_every=1,
                ckpt_every=None, out_dir=str(out), strides=[1, 2], seed=4, cache_frames=True,
                freeze_backbone=False, pose_init="zero", pose_prior=str(data / "prior.pt"))
    base.update(kw)
    return make_train_config("custom", **base)


def test_prior_covers_every_consecutive_pair(prior_data):
    prior = PosePrior.load(str(prior_data / "prior.pt"))
    assert sorted(prior.steps) == [("seq0", i) for i in range(4)]
    assert prior.depth == 2.0


def test_trainer_uses_the_prior_for_its_steps_then_its_own_pose(tmp_path, prior_data):
    Trainer(_cfg(tmp_path, prior_data, pose_prior_steps=1), quiet=True).train()
    train = [json.loads(l) for l in open(tmp_path / "metrics.jsonl") if '"train"' in l]
    assert "pose_prior" in train[0] and math.isfinite(train[0]["pose_prior"]) and train[0]["pose_prior"] > 0
    assert "pose_prior" not in train[1]


def test_prior_loss_is_what_trains_the_pose_head_while_the_prior_warps(tmp_path, prior_data):
    # The prior's pose does the warping, so with weight 0 nothing reaches the zero-initialised
    # last pose layer; with a weight the regression moves it.
    def fc2_after_one_step(out, weight):
        tr = Trainer(_cfg(out, prior_data, max_steps=1, pose_prior_weight=weight), quiet=True)
        tr.train()
        return tr.model.pose_head.fc2.weight.detach()

    assert float(fc2_after_one_step(tmp_path / "a", 0.0).abs().max()) == 0.0
    assert float(fc2_after_one_step(tmp_path / "b", 0.1).abs().max()) > 0.0


def test_difference_pose_head_sees_the_token_difference(tmp_path, prior_data):
    tr = Trainer(_cfg(tmp_path, prior_data, pose_init="difference", pose_head_lr_mult=10.0, max_steps=1), quiet=True)
    head = tr.model.pose_head
    half = head.fc1.out_features // 2
    g = torch.Generator().manual_seed(2)
    a, b = torch.randn(2, 35, head.fc1.in_features // 2, generator=g).unbind(0)

    def hidden(prev, cur):
        return torch.relu(head.fc1(torch.cat([prev, cur], -1)))

    with torch.no_grad():
        assert torch.equal(head.fc2.weight, torch.zeros_like(head.fc2.weight))
        # Swapping the frames swaps each pair of opposite units; equal frames excite none.
        assert torch.allclose(hidden(a, b)[..., :half], hidden(b, a)[..., half:2 * half], atol=1e-6)
        assert float(hidden(a, a).abs().max()) < 1e-6
    tr.train()
    lrs = {id(p): grp["lr"] for grp in tr.optimizer.param_groups for p in grp["params"]}
    assert lrs[id(head.fc1.weight)] == pytest.approx(10.0 * lrs[id(tr.model.patch_embed.proj.weight)])


def test_a_pairs_alignment_does_not_depend_on_its_batch():
    g = torch.Generator().manual_seed(12)
    imgs = gaussian_blur(torch.rand(4, 3, 24, 32, generator=g), 1.0)
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]]).expand(3, 3, 3)
    together = align_pairs(imgs[1:], imgs[:3], K, 2.0, iters=20)
    alone = align_pairs(imgs[2:3], imgs[1:2], K[:1], 2.0, iters=20)
    assert torch.allclose(together[1], alone[0], atol=1e-6)

