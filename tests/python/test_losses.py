"""The finetuning losses (crocodvo.losses, crocodvo.warp) on hand-checked cases."""
import math

import numpy as np
import pytest
import torch

from crocodvo import synthetic
from crocodvo.data import PairDataset, load_tum_sequence
from crocodvo.losses import (LossWeights, depth_inconsistency, direction_loss, gaussian_blur, masked_mean, pair_loss,
                             photometric_error, smoothness_loss, ssim)
from crocodvo.warp import backproject, inverse_warp, pixel_grid, project, transform_points


def K_of(fx=50.0, fy=50.0, cx=15.5, cy=11.5, b=1):
    return torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]).expand(b, 3, 3)


def pose(R=None, t=(0.0, 0.0, 0.0), b=1):
    T = torch.eye(4)
    if R is not None:
        T[:3, :3] = torch.as_tensor(R, dtype=torch.float32)
    T[:3, 3] = torch.tensor(t)
    return T.expand(b, 4, 4)


def textured(b=1, c=3, h=24, w=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    img = torch.rand(b, c, h // 4, w // 4, generator=g)
    return torch.nn.functional.interpolate(img, size=(h, w), mode="bilinear", align_corners=False)


def test_pixel_grid_and_projection_roundtrip():
    g = pixel_grid(3, 4)
    assert g.shape == (3, 12) and g[:, 5].tolist() == [1.0, 1.0, 1.0]   # index 5 = row 1, col 1
    K = K_of()
    depth = torch.full((1, 1, 24, 32), 2.0)
    uv, z = project(backproject(depth, K), K)
    assert torch.allclose(uv, pixel_grid(24, 32)[:2][None], atol=1e-4)
    assert torch.allclose(z, torch.full_like(z, 2.0))


def test_identity_warp_gives_zero_photometric_and_geometric_loss():
    img = textured()
    depth = 1.0 + textured(c=1, seed=1)
    res = direction_loss(img, img, depth, depth, pose(), K_of())
    assert res.valid_fraction.item() == 1.0
    assert res.photometric.item() < 1e-5 and res.geometric.item() < 1e-6
    assert torch.allclose(res.warp.image, img, atol=1e-5)
    assert photometric_error(img, img).abs().max().item() < 1e-5


def test_known_shift_warps_as_expected():
    # X_prev = X_cur + t with t = (tx, 0, 0) at depth Z moves a pixel by fx * tx / Z to the right
    # in prev: the warped image at u samples prev at u + 3 px.
    fx, Z = 50.0, 2.0
    tx = 3.0 * Z / fx
    prev = textured(seed=3)
    depth = torch.full((1, 1, 24, 32), Z)
    w = inverse_warp(prev, depth, depth, pose(t=(tx, 0, 0)), K_of(fx=fx))
    assert torch.allclose(w.coords[0, 0], pixel_grid(24, 32)[0].reshape(24, 32) + 3.0, atol=1e-4)
    assert torch.allclose(w.image[..., :, :29], prev[..., :, 3:], atol=1e-5)
    assert w.valid[0, 0, :, :29].all() and not w.valid[0, 0, :, 29:].any()
    assert torch.allclose(w.projected_depth, depth)
    # a forward motion changes the projected depth: X_prev = X_cur + (0, 0, 0.5)
    w2 = inverse_warp(prev, depth, depth, pose(t=(0, 0, 0.5)), K_of())
    assert torch.allclose(w2.projected_depth, torch.full_like(depth, Z + 0.5))
    dd = depth_inconsistency(w2.projected_depth, w2.sampled_depth)
    assert torch.allclose(dd, torch.full_like(dd, 0.5 / (2 * Z + 0.5)))


def test_rotation_convention_matches_T_prev_cur():
    # cur is prev rotated by +yaw about y: X_prev = R_y(a) X_cur. A point on cur's optical axis
    # lands at u = cx + fx tan(a) in prev.
    a = 0.05
    R = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    depth = torch.full((1, 1, 24, 32), 3.0)
    w = inverse_warp(textured(), depth, depth, pose(R=R), K_of(cx=16.0, cy=12.0))
    assert abs(w.coords[0, 0, 12, 16].item() - (16.0 + 50.0 * math.tan(a))) < 1e-3
    assert abs(w.coords[0, 1, 12, 16].item() - 12.0) < 1e-3


def test_ssim_and_photometric_mix():
    x = textured(seed=5)
    assert torch.allclose(ssim(x, x), torch.ones_like(x), atol=1e-4)
    y = (x + 0.1).clamp(0, 1)
    l1 = (x - y).abs().mean(1, keepdim=True)
    dssim = ((1 - ssim(x, y)) / 2).clamp(0, 1).mean(1, keepdim=True)
    assert torch.allclose(photometric_error(x, y), 0.15 * l1 + 0.85 * dssim, atol=1e-6)
    assert torch.allclose(photometric_error(x, y, ssim_weight=0.0), l1, atol=1e-6)


def test_gaussian_blur():
    x = textured(seed=3)
    assert gaussian_blur(x, 0.0) is x
    flat = torch.full((1, 3, 17, 23), 0.37)
    assert torch.allclose(gaussian_blur(flat, 2.5), flat, atol=1e-6)  # weights sum to 1, borders replicated
    noise = torch.rand(1, 3, 24, 32, generator=torch.Generator().manual_seed(1))
    y = gaussian_blur(noise, 2.0)
    assert y.shape == noise.shape
    assert torch.allclose(y.mean(), noise.mean(), atol=0.02)
    # A blur removes high frequencies: the total variation drops a lot, and more with sigma.
    tv = lambda t: (t[..., 1:] - t[..., :-1]).abs().mean() + (t[..., 1:, :] - t[..., :-1, :]).abs().mean()
    assert tv(y) < 0.5 * tv(noise) and tv(gaussian_blur(noise, 4.0)) < tv(y)
    # A unit impulse away from the borders spreads into the normalised separable Gaussian.
    imp = torch.zeros(1, 1, 31, 31)
    imp[0, 0, 15, 15] = 1.0
    out = gaussian_blur(imp, 1.5)[0, 0]
    t = torch.arange(-15, 16, dtype=torch.float32)
    g = torch.exp(-0.5 * (t / 1.5) ** 2) * (t.abs() <= 5)
    g = g / g.sum()
    assert torch.allclose(out, g[:, None] * g[None, :], atol=1e-6)


def test_geometric_term_and_mask_values():
    a = torch.tensor([1.0, 2.0, 3.0]).view(1, 1, 1, 3)
    b = torch.tensor([1.0, 1.0, 1.0]).view(1, 1, 1, 3)
    assert torch.allclose(depth_inconsistency(a, b), torch.tensor([0.0, 1 / 3, 0.5]).view(1, 1, 1, 3))
    m = torch.tensor([1.0, 0.0, 1.0]).view(1, 1, 1, 3)
    assert masked_mean(depth_inconsistency(a, b), m).item() == pytest.approx(0.25)


def test_smoothness_is_edge_aware_and_scale_invariant():
    h, w = 16, 20
    flat = torch.full((1, 3, h, w), 0.5)
    ramp_depth = 1.0 + torch.linspace(0, 1, w).expand(1, 1, h, w)
    assert smoothness_loss(torch.full((1, 1, h, w), 2.0), flat).item() == 0.0
    s1 = smoothness_loss(ramp_depth, flat)
    assert s1.item() > 0
    assert smoothness_loss(7.0 * ramp_depth, flat).item() == pytest.approx(s1.item(), rel=1e-5)
    # a depth step under an image edge costs less than the same step in a flat image
    step = torch.ones(1, 1, h, w)
    step[..., w // 2:] = 2.0
    edge = flat.clone()
    edge[..., w // 2:] = 1.0
    assert smoothness_loss(step, edge).item() < smoothness_loss(step, flat).item()
    # hand value: one column jump of the normalised disparity, squared, averaged
    disp = 1 / step
    n = disp / disp.mean()
    jump = (n[0, 0, 0, w // 2] - n[0, 0, 0, w // 2 - 1]).abs().item()
    expect = (jump ** 2) * h / (h * (w - 1))
    assert smoothness_loss(step, flat).item() == pytest.approx(expect, rel=1e-5)
    assert smoothness_loss(step, flat, power=1).item() == pytest.approx(jump * h / (h * (w - 1)), rel=1e-5)


def test_total_is_weighted_sum_and_symmetric_pair():
    cur, prev = textured(seed=7), textured(seed=8)
    dc, dp = 1.0 + textured(c=1, seed=9), 1.0 + textured(c=1, seed=10)
    dc.requires_grad_(True)
    T = pose(t=(0.02, 0.0, 0.01))
    Tinv = torch.linalg.inv(T)
    r = direction_loss(cur, prev, dc, dp, T, K_of())
    assert r.total.item() == pytest.approx(r.photometric.item() + 0.5 * r.geometric.item()
                                           + 0.1 * r.smoothness.item(), rel=1e-6)
    p = pair_loss(cur, prev, dc, dp, T, Tinv, K_of())
    q = pair_loss(prev, cur, dp, dc, Tinv, T, K_of())
    assert p["loss"].item() == pytest.approx(q["loss"].item(), rel=1e-6)
    p["loss"].backward()  # differentiable end to end
    assert torch.isfinite(dc.grad).all() and dc.grad.abs().sum() > 0


@pytest.fixture(scope="module")
def synthetic_pairs(tmp_path_factory):
    root = tmp_path_factory.mktemp("syn")
    synthetic.generate_sequence(str(root / "static"), 5, 64, 48, seed=11)
    synthetic.generate_sequence(str(root / "moving"), 5, 64, 48, seed=12, moving_object=True, supersample=1)
    return root


def _gt_items(seq_dir, stride, idx=0):
    seq = load_tum_sequence(str(seq_dir))
    ds = PairDataset([seq], 64, 48, strides=(stride,), with_depth=True)
    it = ds[idx]
    si, i, j = ds.pairs[idx]
    dprev = torch.from_numpy(seq.read_depth(i))[None, None]
    return seq, it, dprev, (i, j)


def test_ground_truth_depth_and_pose_give_near_zero_geometric_loss(synthetic_pairs):
    seq, it, dprev, _ = _gt_items(synthetic_pairs / "static", stride=3)
    cur, prev, K, T = it["cur"][None], it["prev"][None], it["K"][None], it["pose_prev_cur"][None]
    gt = direction_loss(cur, prev, it["depth_cur"][None], dprev, T, K)
    ident = direction_loss(cur, prev, it["depth_cur"][None], dprev, torch.eye(4)[None], K)
    assert gt.geometric.item() < 3e-3
    # the photometric residual with the true geometry is aliasing only (64x48 renders)
    assert gt.photometric.item() < 0.6 * ident.photometric.item()
    assert gt.valid_fraction.item() > 0.8


def test_mask_down_weights_an_inserted_moving_object(synthetic_pairs):
    seq, it, dprev, (i, j) = _gt_items(synthetic_pairs / "moving", stride=4)
    scene = synthetic.make_scene(12, moving_object=True)
    intr = synthetic.intrinsics_from_fov(64, 48)
    _, _, ids = synthetic.render_frame(scene, seq.poses[j], intr, 64, 48, time=seq.timestamps[j],
                                       supersample=1, return_ids=True)
    moving = torch.from_numpy(ids == scene.moving_id)
    assert moving.sum() > 10, "the moving box must be in view for this test"
    r = direction_loss(it["cur"][None], it["prev"][None], it["depth_cur"][None], dprev,
                       it["pose_prev_cur"][None], it["K"][None])
    mask = r.mask[0, 0]
    valid = r.warp.valid[0, 0] > 0
    static = valid & ~moving
    on_obj = valid & moving
    assert mask[static].mean().item() > 0.99
    assert mask[on_obj].mean().item() < mask[static].mean().item() - 0.05
