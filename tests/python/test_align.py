"""The pose bootstrap (crocodvo.align): axis-angle inverse, composition of consecutive poses,
direct alignment recovering a known motion, and the trainer's use of a prior."""
import json
import math
import os
import re

import pytest
import torch

from crocodvo import synthetic
from crocodvo.align import (PRIOR_FORMAT, PosePrior, align_pairs, align_sequences, forward_camera_prior,
                            load_prior, merge_priors, pose_prior_loss, refine_with_long_pairs)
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


def test_merged_priors_keep_each_rooms_poses_and_refuse_overlap_or_another_scale():
    a, b = _random_prior(5, "roomA"), _random_prior(7, "roomB")
    b["T_prev_cur"] = b["T_prev_cur"].flip(0).contiguous()  # not a copy of roomA's poses
    b["T_long"] = torch.eye(4).repeat(2, 1, 1)  # long pairs are already folded into the steps
    merged = merge_priors([a, b])
    assert set(merged) == {"format", "depth", "size", "iters", "keys", "T_prev_cur"}
    prior = PosePrior(merged)
    for c, name, n in ((a, "roomA", 5), (b, "roomB", 7)):
        for i in range(n):
            assert torch.equal(prior.lookup(name, i, i + 1), c["T_prev_cur"][i].float())
    assert merged["keys"] == a["keys"] + b["keys"]
    with pytest.raises(ValueError, match="sequence roomA is in priors 0 and 1"):
        merge_priors([a, _random_prior(3, "roomA")])
    with pytest.raises(ValueError, match="different scales"):
        merge_priors([a, dict(b, depth=3.0)])
    with pytest.raises(ValueError, match="not a pose prior"):
        merge_priors([a, dict(b, format="x")])


def test_merge_priors_script_writes_the_merge_and_names_an_overlap(tmp_path):
    import os
    import subprocess
    import sys
    script = os.path.join(os.path.dirname(__file__), "..", "..", "scripts", "merge_priors.py")
    a, b = _random_prior(4, "roomA"), _random_prior(3, "roomB")
    torch.save(a, tmp_path / "a.pt")
    torch.save(b, tmp_path / "b.pt")
    run = subprocess.run([sys.executable, script, str(tmp_path / "a.pt"), str(tmp_path / "b.pt"),
                          "--out", str(tmp_path / "ab.pt")], check=True, capture_output=True, text=True)
    assert "7 consecutive poses of 2 sequences" in run.stdout
    merged = load_prior(tmp_path / "ab.pt")
    assert merged["keys"] == a["keys"] + b["keys"]
    assert torch.equal(merged["T_prev_cur"], torch.cat([a["T_prev_cur"], b["T_prev_cur"]]))
    bad = subprocess.run([sys.executable, script, str(tmp_path / "a.pt"), str(tmp_path / "a.pt"),
                          "--out", str(tmp_path / "aa.pt")], capture_output=True, text=True)
    assert bad.returncode != 0 and "sequence roomA is in priors 0 and 1" in bad.stderr
    assert not (tmp_path / "aa.pt").exists()
    run = subprocess.run([sys.executable, script, str(tmp_path / "a.pt"), "--forward-camera",
                          "--out", str(tmp_path / "af.pt")], check=True, capture_output=True, text=True)
    assert torch.equal(load_prior(tmp_path / "af.pt")["T_prev_cur"], forward_camera_prior(a)["T_prev_cur"])
    assert not torch.allclose(forward_camera_prior(a)["T_prev_cur"], a["T_prev_cur"])


def _sideways_biased(six_true: torch.Tensor, beta: float, depth: float) -> torch.Tensor:
    """The bias forward_camera_prior removes: translations turned by beta about y, the yaw
    lowered by beta * t_z / depth (t_z of the turned translation)."""
    c, s = math.cos(beta), math.sin(beta)
    turn = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)
    out = six_true.clone()
    out[:, 3:] = six_true[:, 3:] @ turn.T
    out[:, 1] -= beta * out[:, 5] / depth
    return out


def test_a_flat_depth_trades_a_depth_slope_for_a_sideways_turn_of_the_motion():
    # The bas-relief ambiguity forward_camera_prior is for: a forward, yawing camera over a
    # scene whose inverse depth slopes across the image (rho0 (1 + k x)) moves the pixels as a
    # constant depth does under the motion turned sideways by beta = k (the yaw traded
    # accordingly); forward_camera_prior maps that pose back to the true one.
    w, h, depth, k = 80, 64, 3.0, 0.2
    f = 0.5 * w / math.tan(math.radians(35))
    K = torch.tensor([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]], dtype=torch.float64)
    x = (torch.arange(w, dtype=torch.float64) - (w - 1) / 2) / f
    sloped = (depth / (1 + k * x)).view(1, 1, 1, w).expand(1, 1, h, w).contiguous()
    flat = torch.full((1, 1, h, w), depth, dtype=torch.float64)
    img = torch.rand(1, 1, h, w, dtype=torch.float64)

    def where(six, d):
        return inverse_warp(img, d, d, pose6_to_matrix(six), K).coords

    true = torch.tensor([[0.0, math.radians(-1.0), 0.0, 0.0, 0.0, 0.03]], dtype=torch.float64)
    seen = where(true, sloped)
    biased = _sideways_biased(true, k, depth)
    assert (where(biased, flat) - seen).abs().max() < 0.2 * (where(true, flat) - seen).abs().max()
    assert (where(_sideways_biased(true, -k, depth), flat) - seen).abs().max() > (where(true, flat) - seen).abs().max()
    prior = {"format": PRIOR_FORMAT, "depth": depth, "size": [w, h], "iters": 1,
             "keys": [("room", 0, 1)], "T_prev_cur": pose6_to_matrix(biased)}
    back = matrix_to_pose6(forward_camera_prior(prior)["T_prev_cur"])
    assert torch.allclose(back, true, atol=1e-6)


def test_forward_camera_prior_removes_each_rooms_own_sideways_angle():
    g = torch.Generator().manual_seed(11)
    depth, rooms, priors = 3.0, {"roomA": 0.2, "roomB": -0.15}, []
    truth = {}
    for name, beta in rooms.items():
        # a walk with yaw and sway whose sideways angles cancel exactly over the room
        n = 10
        angles = 0.1 * torch.rand(n // 2, generator=g, dtype=torch.float64)
        angles = torch.cat([angles, -angles])
        length = 0.02 + 0.02 * torch.rand(n, generator=g, dtype=torch.float64)
        six = torch.zeros(n, 6, dtype=torch.float64)
        six[:, :3] = 0.01 * torch.randn(n, 3, generator=g, dtype=torch.float64)
        six[:, 3] = length * torch.sin(angles)
        six[:, 4] = 0.1 * length * torch.randn(n, generator=g, dtype=torch.float64)
        six[:, 5] = length * torch.cos(angles)
        truth[name] = six
        priors.append({"format": PRIOR_FORMAT, "depth": depth, "size": [80, 64], "iters": 60,
                       "keys": [(name, i, i + 1) for i in range(n)],
                       "T_prev_cur": pose6_to_matrix(_sideways_biased(six, beta, depth))})
    fixed = forward_camera_prior(merge_priors(priors))
    assert set(fixed) == {"format", "depth", "size", "iters", "keys", "T_prev_cur"}
    assert fixed["keys"] == priors[0]["keys"] + priors[1]["keys"]
    prior = PosePrior(fixed)
    for name, six in truth.items():
        got = matrix_to_pose6(torch.stack([prior.lookup(name, i, i + 1).double() for i in range(len(six))]))
        assert torch.allclose(got, six, atol=1e-6), name
        biased = _sideways_biased(six, rooms[name], depth)
        assert (biased - six).abs().max() > 1e-3  # the bias was there to remove
    with pytest.raises(ValueError, match="not a pose prior"):
        forward_camera_prior(dict(priors[0], format="x"))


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


def _direction_error_deg(T, truth):
    a, b = T[:, :3, 3].double(), truth[:, :3, 3].double()
    cos = (a * b).sum(1) / (a.norm(dim=1) * b.norm(dim=1))
    return torch.rad2deg(torch.acos(cos.clamp(-1, 1)))


def test_free_depth_keeps_the_translation_a_constant_depth_bends():
    # A floor-like scene, depth from 5 m (top rows) to 2 m (bottom), a forward motion. Started
    # at the true motion, the constant-depth alignment trades the pitch against a vertical
    # translation to fit the depth layout (the prior's bias on generated rooms); with a free depth
    # grid the true motion stays the optimum.
    g = torch.Generator().manual_seed(21)
    h, w = 48, 64
    prev = gaussian_blur(torch.rand(1, 3, h, w, generator=g), 1.5)
    prev = (prev - prev.min()) / (prev.max() - prev.min())
    K = torch.tensor([[50.0, 0, (w - 1) / 2], [0, 50.0, (h - 1) / 2], [0, 0, 1]])[None]
    rows = torch.linspace(5.0, 2.0, h).view(1, 1, h, 1).expand(1, 1, h, w)
    truth = pose6_to_matrix(torch.tensor([[0.004, -0.01, 0.002, 0.01, -0.015, 0.1]]))
    cur = inverse_warp(prev, rows, rows, truth, K).image
    kw = dict(iters=150, init=truth, lr=1e-3, blur_sigma=1.5)
    constant = align_pairs(cur, prev, K, 3.0, **kw)
    free = align_pairs(cur, prev, K, 3.0, depth_cell=4, **kw)
    err_constant, err_free = float(_direction_error_deg(constant, truth)), float(_direction_error_deg(free, truth))
    assert err_constant > 20.0, (err_free, err_constant)
    assert err_free < 4.0, (err_free, err_constant)
    # A given depth with the scene's layout (here the truth at the wrong scale, as a trained
    # model's would be) keeps the true direction too: the scale is the constant's, not the map's.
    given = align_pairs(cur, prev, K, 3.0, depth_maps=(1.7 * rows, 1.7 * rows), **kw)
    assert float(_direction_error_deg(given, truth)) < 4.0
    scale = 3.0 / float(rows.log().mean().exp())
    assert math.isclose(float(given[0, :3, 3].norm()), scale * float(truth[0, :3, 3].norm()), rel_tol=0.1)
    with pytest.raises(ValueError, match="finite and positive"):
        align_pairs(cur, prev, K, 3.0, depth_maps=(rows, torch.zeros_like(rows)), iters=1)


def _trajectory_steps(n, g):
    """Consecutive T_prev_cur of a smooth forward path with a slow, varying yaw."""
    yaw = 0.01 + 0.005 * torch.sin(torch.arange(n, dtype=torch.float64) / 5)
    six = torch.zeros(n, 6, dtype=torch.float64)
    six[:, 1], six[:, 5] = yaw, 0.03
    six[:, 3] = 0.004 * torch.cos(torch.arange(n, dtype=torch.float64) / 7)
    return pose6_to_matrix(six + 1e-4 * torch.randn(n, 6, generator=g, dtype=torch.float64))


def _chain(steps, stride):
    world = [torch.eye(4, dtype=torch.float64)]
    for T in steps:
        world.append(world[-1] @ T)
    world = torch.stack(world)
    return torch.linalg.inv(world[:-stride]) @ world[stride:]


def test_long_pairs_straighten_biased_consecutive_translations():
    g = torch.Generator().manual_seed(8)
    truth = _trajectory_steps(40, g)
    # The consecutive translations tilted 15 deg upwards (about the camera x axis), rotations kept.
    tilt = axis_angle_to_matrix(torch.tensor([[math.radians(15.0), 0.0, 0.0]], dtype=torch.float64))[0]
    biased = truth.clone()
    biased[:, :3, 3] = biased[:, :3, 3] @ tilt.T
    # The long pairs' translations come with arbitrary scales of their own.
    long_T = _chain(truth, 8)
    long_T[:, :3, 3] *= torch.rand(len(long_T), 1, generator=g, dtype=torch.float64) + 0.5
    refined = refine_with_long_pairs(biased.float(), long_T.float(), 8).double()
    before, after = _direction_error_deg(biased, truth), _direction_error_deg(refined, truth)
    assert float(before.mean()) == pytest.approx(15.0, abs=0.1)
    assert float(after.mean()) < 3.0, float(after.mean())
    assert float(_direction_error_deg(_chain(refined, 4), _chain(truth, 4)).mean()) < 2.0
    lengths = refined[:, :3, 3].norm(dim=1) / truth[:, :3, 3].norm(dim=1)
    assert float((lengths - 1).abs().max()) < 0.1
    rot_err = (refined[:, :3, :3].transpose(1, 2) @ truth[:, :3, :3] - torch.eye(3, dtype=torch.float64)).flatten(1).norm(dim=1)
    assert float(rot_err.max()) < 1e-3
    # Consistent inputs stay put, but for the constant-velocity term's pull on a path whose
    # sideways motion varies (and Adam's last steps).
    same = _direction_error_deg(refine_with_long_pairs(truth.float(), _chain(truth, 8).float(), 8).double(), truth)
    assert float(same.mean()) < 0.5 and float(same.max()) < 1.0, (float(same.mean()), float(same.max()))
    with pytest.raises(ValueError, match=r"32 long pairs for 41 frames at stride 8 \(expected 33\)"):
        refine_with_long_pairs(truth.float(), _chain(truth, 8).float()[1:], 8)


@pytest.fixture(scope="module")
def prior_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("prior")
    synthetic.generate_sequence(str(root / "data" / "seq0"), 5, 56, 40, seed=31, supersample=1)
    content = align_sequences(load_tum_root(str(root / "data")), 28, 20, depth=2.0, iters=3,
                              log=lambda m: None)
    torch.save(content, root / "prior.pt")
    return root


def test_long_pairs_reuse_the_direct_poses_and_keep_the_prior_format(prior_data):
    direct = load_prior(prior_data / "prior.pt")
    seqs = load_tum_root(str(prior_data / "data"))
    content = align_sequences(seqs, 28, 20, depth=2.0, iters=3, log=lambda m: None, long_stride=2,
                              long_iters=3, steps_from=direct)
    assert torch.equal(content["T_prev_cur_direct"], direct["T_prev_cur"])
    assert content["keys"] == direct["keys"]
    assert content["long_keys"] == [("seq0", i, i + 2) for i in range(3)] and content["T_long"].shape == (3, 4, 4)
    assert not torch.allclose(content["T_prev_cur"], direct["T_prev_cur"])
    assert sorted(PosePrior(content).steps) == [("seq0", i) for i in range(4)]
    with pytest.raises(ValueError, match="aligned at size/depth/iters"):
        align_sequences(seqs, 28, 20, depth=3.0, iters=3, log=lambda m: None, long_stride=2, steps_from=direct)
    with pytest.raises(KeyError, match="seq0 frames 0->1"):
        align_sequences(seqs, 28, 20, depth=2.0, iters=3, log=lambda m: None, long_stride=2,
                        steps_from=dict(direct, keys=[("other", i, i + 1) for i in range(4)]))


def test_long_pairs_aligned_with_a_model_depth(prior_data):
    from crocodvo.align import model_depth_maps
    from crocodvo.config import get_config
    from crocodvo.model import CroCoDVO
    torch.manual_seed(2)
    model = CroCoDVO(get_config("crocodvo-tiny", img_width=112, img_height=80)).eval()
    seqs = load_tum_root(str(prior_data / "data"))
    maps = model_depth_maps(model, seqs[0], 28, 20, batch=2)
    # Frame 3 paired with frame 2, at the model's size, then area-resized to the alignment size.
    from crocodvo.data.common import PairDataset
    ds = PairDataset(seqs, 112, 80, [1])
    mean, std = torch.tensor(model.cfg.mean).view(1, 3, 1, 1), torch.tensor(model.cfg.std).view(1, 3, 1, 1)
    with torch.no_grad():
        d3 = model((ds.frame(0, 3)[None] - mean) / std, (ds.frame(0, 2)[None] - mean) / std).depth
    assert maps.shape == (5, 1, 20, 28)
    assert torch.allclose(maps[3], torch.nn.functional.avg_pool2d(d3, 4)[0], rtol=1e-5, atol=1e-6)
    direct = load_prior(prior_data / "prior.pt")
    kw = dict(depth=2.0, iters=3, log=lambda m: None, long_stride=2, long_iters=3, depth_cell=0, steps_from=direct)
    with_model = align_sequences(seqs, 28, 20, depth_model=model, **kw)
    constant = align_sequences(seqs, 28, 20, **kw)
    assert with_model["long_depth_from_model"] and not constant["long_depth_from_model"]
    assert not torch.allclose(with_model["T_long"], constant["T_long"])
    # A second round starts its long pairs from the corrected poses it is given.
    again = align_sequences(seqs, 28, 20, **dict(kw, long_iters=0, steps_from=with_model))
    chained = PosePrior(with_model)
    start = torch.stack([chained.lookup("seq0", i, i + 2) for i in range(3)])
    assert torch.allclose(again["T_long"], start, atol=1e-5)
    assert torch.equal(again["T_prev_cur_direct"], direct["T_prev_cur"])
    with pytest.raises(ValueError, match="needs long_stride"):
        align_sequences(seqs, 28, 20, depth=2.0, iters=3, log=lambda m: None, steps_from=direct, depth_model=model)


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



def test_prior_errors_measure_a_prior_against_the_ground_truth(prior_data):
    from crocodvo.align import prior_errors
    from crocodvo.data import relative_pose
    seqs = load_tum_root(str(prior_data / "data"))
    seq = seqs[0]
    gt = torch.stack([torch.from_numpy(relative_pose(seq.poses[i], seq.poses[i + 1])).float() for i in range(len(seq) - 1)])
    content = {"format": PRIOR_FORMAT, "depth": 2.0, "size": [28, 20], "iters": 0,
               "keys": [("seq0", i, i + 1) for i in range(len(seq) - 1)], "T_prev_cur": gt}
    exact = prior_errors(PosePrior(content), seqs, strides=(1, 2))
    assert exact["rotation_err_deg"] < 0.05 and exact["translation_dir_err_deg_s2"] < 0.05
    # Every translation turned 10 deg about an axis at right angles to it.
    tilted = gt.clone()
    for T in tilted:
        axis = torch.nn.functional.normalize(torch.linalg.cross(T[:3, 3], torch.tensor([0.3, 1.0, 0.2])), dim=0)
        T[:3, 3] = axis_angle_to_matrix(math.radians(10.0) * axis[None])[0] @ T[:3, 3]
    errors = prior_errors(PosePrior(dict(content, T_prev_cur=tilted)), seqs, strides=(1,))
    assert errors["translation_dir_err_deg_s1"] == pytest.approx(10.0, abs=0.01)
    assert errors["rotation_err_deg"] < 0.05
    import dataclasses
    assert prior_errors(PosePrior(content), [dataclasses.replace(seq, poses=None)], strides=(1,)) == {}


def test_ground_truth_prior_is_the_true_motion_and_refuses_missing_poses(tmp_path, prior_data):
    import dataclasses
    import os
    import subprocess
    import sys

    import numpy as np

    from crocodvo.align import ground_truth_prior, prior_errors
    from crocodvo.data import relative_pose
    seqs = load_tum_root(str(prior_data / "data"))
    seq = seqs[0]
    content = ground_truth_prior(seqs, depth=2.0)
    assert content["keys"] == [("seq0", i, i + 1) for i in range(len(seq) - 1)]
    for (_, i, j), T in zip(content["keys"], content["T_prev_cur"]):
        want = torch.from_numpy(relative_pose(seq.poses[i], seq.poses[j])).float()
        assert torch.equal(T, want) and float((T[:3, 3]).norm()) > 1e-4
    errors = prior_errors(PosePrior(content), seqs, strides=(1, 2))
    assert errors["rotation_err_deg"] < 1e-3 and errors["translation_dir_err_deg_s2"] < 1e-3
    with pytest.raises(ValueError, match="no ground-truth poses"):
        ground_truth_prior([dataclasses.replace(seq, poses=None)])
    holed = seq.poses.copy()
    holed[2] = np.nan
    with pytest.raises(ValueError, match="frame 2"):
        ground_truth_prior([dataclasses.replace(seq, poses=holed)])
    # The script writes the same content; the trainer takes it as a prior.
    script = os.path.join(os.path.dirname(__file__), "..", "..", "scripts", "align_pairs.py")
    cmd = [sys.executable, script, "--data-root", str(prior_data / "data"), "--depth", "2", "--ground-truth"]
    run = subprocess.run(cmd + ["--out", str(tmp_path / "gt.pt")], check=True, capture_output=True, text=True)
    assert "a diagnostic" in run.stdout
    saved = load_prior(tmp_path / "gt.pt")
    assert saved["keys"] == content["keys"] and torch.equal(saved["T_prev_cur"], content["T_prev_cur"])
    bad = subprocess.run(cmd + ["--out", str(tmp_path / "x.pt"), "--long-stride", "3"], capture_output=True, text=True)
    assert bad.returncode != 0 and "aligns nothing" in bad.stderr and not (tmp_path / "x.pt").exists()
    Trainer(_cfg(tmp_path / "run", prior_data, max_steps=1, pose_prior=str(tmp_path / "gt.pt")), quiet=True).train()
    train = [json.loads(l) for l in open(tmp_path / "run" / "metrics.jsonl") if '"train"' in l]
    assert math.isfinite(train[0]["pose_prior"]) and train[0]["pose_prior"] > 0


def test_align_pairs_script_builds_the_two_stage_prior(tmp_path):
    import os
    import subprocess
    import sys
    for k, seed in enumerate((41, 42)):
        synthetic.generate_sequence(str(tmp_path / "data" / f"seq{k}"), 6, 56, 40, seed=seed, supersample=1)
    script = os.path.join(os.path.dirname(__file__), "..", "..", "scripts", "align_pairs.py")
    common = [sys.executable, script, "--data-root", str(tmp_path / "data"), "--width", "28", "--height", "20",
              "--depth", "2", "--iters", "3"]
    subprocess.run(common + ["--out", str(tmp_path / "direct.pt")], check=True, capture_output=True)
    run = subprocess.run(common + ["--out", str(tmp_path / "prior.pt"), "--steps-from", str(tmp_path / "direct.pt"),
                                   "--long-stride", "3", "--long-iters", "2", "--jobs", "2"],
                         check=True, capture_output=True, text=True)
    assert "against ground truth (diagnostic only): rotation_err_deg" in run.stdout
    direct, prior = load_prior(tmp_path / "direct.pt"), load_prior(tmp_path / "prior.pt")
    order = {key: k for k, key in enumerate(direct["keys"])}
    assert sorted(prior["keys"]) == sorted(direct["keys"]) and len(prior["keys"]) == 10
    assert torch.equal(prior["T_prev_cur_direct"], direct["T_prev_cur"][[order[k] for k in prior["keys"]]])
    assert sorted(prior["long_keys"]) == [(f"seq{s}", i, i + 3) for s in (0, 1) for i in range(3)]
    assert prior["T_long"].shape == (6, 4, 4) and prior["long_stride"] == 3
    assert sorted(PosePrior(prior).steps) == sorted((n, i) for n, i, _ in direct["keys"])
    bad = subprocess.run(common + ["--out", str(tmp_path / "x.pt"), "--depth-from", str(tmp_path / "direct.pt")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "needs --long-stride" in bad.stderr and not (tmp_path / "x.pt").exists()


@pytest.mark.parametrize("to_encoder", [True, False])
def test_pose_gradient_reaches_the_encoder_only_when_asked(tmp_path, prior_data, to_encoder):
    tr = Trainer(_cfg(tmp_path, prior_data, pose_init="difference", pose_grad_to_encoder=to_encoder), quiet=True)
    g = torch.Generator().manual_seed(6)
    cur, prev = torch.randn(2, 2, 3, 80, 112, generator=g).unbind(0)
    with torch.no_grad():  # fc2 starts at zero, which would stop every pose gradient
        tr.model.pose_head.fc2.weight.copy_(torch.randn(tr.model.pose_head.fc2.weight.shape, generator=g))
    out_cur, out_prev = tr.pair(cur, prev)
    encoder_weight = tr.model.patch_embed.proj.weight
    head_weight = tr.model.pose_head.fc1.weight
    pose_grad = torch.autograd.grad((out_cur.pose6.square().sum() + out_prev.pose6.square().sum()),
                                    [encoder_weight, head_weight], allow_unused=True, retain_graph=True)
    assert pose_grad[1] is not None and float(pose_grad[1].abs().max()) > 0
    reaches = pose_grad[0] is not None and float(pose_grad[0].abs().max()) > 0
    assert reaches == to_encoder
    # The depth's gradient reaches the encoder either way, and the outputs are the same.
    assert float(torch.autograd.grad(out_cur.depth.sum(), encoder_weight)[0].abs().max()) > 0
    with torch.no_grad():
        ref = tr.model(cur, prev)
    assert torch.allclose(ref.pose6, out_cur.pose6, atol=1e-6) and torch.allclose(ref.pose, out_cur.pose, atol=1e-6)


def test_online_refinement_warps_with_the_refined_pose_at_the_priors_length(tmp_path, prior_data, monkeypatch):
    from crocodvo import pose_refine
    calls = []
    original = pose_refine.refine_prior_poses

    def spy(cur, prev, depth, K, T_prior):
        out = original(cur, prev, depth, K, T_prior)
        calls.append((T_prior.clone(), out.clone()))
        return out

    monkeypatch.setattr(pose_refine, "refine_prior_poses", spy)
    Trainer(_cfg(tmp_path / "a", prior_data, max_steps=3, pose_refine_start=1), quiet=True).train()
    assert len(calls) == 2  # steps 1 and 2, not step 0
    for before, after in calls:
        assert not torch.allclose(before, after)
        assert torch.allclose(before[:, :3, 3].norm(dim=1), after[:, :3, 3].norm(dim=1), rtol=1e-5)
    with pytest.raises(ValueError, match="needs pose_prior"):
        Trainer(_cfg(tmp_path / "b", prior_data, pose_prior=None, pose_refine_start=0), quiet=True)


PRIORS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                          "data", "priors")
COMMITTED_PRIORS = sorted(f for f in os.listdir(PRIORS_DIR) if f.endswith(".pt"))


def test_priors_are_committed():
    assert COMMITTED_PRIORS, PRIORS_DIR


@pytest.mark.parametrize("name", COMMITTED_PRIORS)
def test_committed_prior_holds_its_rooms_forward_camera_corrected(name):
    """data/priors/seqA-B.pt: a valid prior at the preset's constant depth, rooms A..B and no
    other, each with its 149 consecutive steps of a 150-frame room, finite steps that move, and
    each room's mean sideways angle removed (what forward_camera_prior leaves; checked on the
    rooms whose steps all go forward: a backward step's angle near 180 deg wraps, which the
    arithmetic mean does not undo exactly, docs/TRAINING.md)."""
    first, last = (int(v) for v in re.fullmatch(r"seq(\d+)-(\d+)\.pt", name).groups())
    content = load_prior(os.path.join(PRIORS_DIR, name))
    PosePrior(content)  # validates
    assert float(content["depth"]) == make_train_config("synthetic-small").depth_init
    rooms = [f"seq{s}" for s in range(first, last + 1)]
    keys = [(str(k[0]), int(k[1]), int(k[2])) for k in content["keys"]]
    assert sorted(keys) == sorted((r, i, i + 1) for r in rooms for i in range(149))
    six = matrix_to_pose6(content["T_prev_cur"].double())
    assert torch.isfinite(six).all()
    t = six[:, 3:]
    assert float(t.norm(dim=1).mean()) > 1e-3  # the camera moves (some steps nearly stop)
    forward = 0
    for room in rooms:
        steps = t[[k for k, key in enumerate(keys) if key[0] == room]]
        if bool((steps[:, 2] > 0).all()):
            forward += 1
            assert abs(float(torch.atan2(steps[:, 0], steps[:, 2]).mean())) < 1e-6, room
    assert forward >= len(rooms) // 2


def test_committed_priors_join_into_one():
    """The files are disjoint rooms at one depth: merge_priors (which refuses anything else)
    joins them into the prior of their union."""
    contents = [load_prior(os.path.join(PRIORS_DIR, n)) for n in COMMITTED_PRIORS]
    joined = merge_priors(contents)
    PosePrior(joined)
    assert len(joined["keys"]) == sum(len(c["keys"]) for c in contents)
    assert torch.equal(joined["T_prev_cur"], torch.cat([c["T_prev_cur"] for c in contents]))
