"""Tests of the CroCo-DVO PyTorch reference (models/crocodvo). Small configs, < 60 s."""
import argparse
import math

import numpy as np
import pytest
import torch

from crocodvo import (CroCoDVO, VARIANTS, axis_angle_to_matrix, config_from_croco,
                      freeze_backbone_for_adapters, get_config, images_to_tensor,
                      load_croco_backbone, load_training_checkpoint, parse_croco_kwargs,
                      pose6_to_matrix, randomize_for_tests, run_stream, save_training_checkpoint)
from crocodvo.layers import Attention, DecoderBlock, EncoderBlock
from crocodvo.pos_embed import RoPE2D, cosine_pos_embed_2d, patch_positions

POS_EMBEDS = ("cosine", "RoPE100")


def tiny(variant="dvo+dpt+ad", **kw):
    return get_config("crocodvo-tiny", variant, **kw)


def random_model(cfg, seed=0):
    return randomize_for_tests(CroCoDVO(cfg), seed).eval()


def random_images(cfg, n=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(1, 3, cfg.img_height, cfg.img_width, generator=g) for _ in range(n)]


# ---- the CroCo state-dict names, written out independently of the model ---------------------
def croco_backbone_shapes(enc_dim, enc_depth, dec_dim, dec_depth, mlp_ratio=4, patch=16,
                          n_tokens=None, cosine=True):
    """name -> shape of an official CroCo backbone (no pretraining-only tensors)."""
    s = {"patch_embed.proj.weight": (enc_dim, 3, patch, patch), "patch_embed.proj.bias": (enc_dim,)}
    if cosine:
        s["enc_pos_embed"] = (n_tokens, enc_dim)
        s["dec_pos_embed"] = (n_tokens, dec_dim)

    def lin(name, i, o):
        s[name + ".weight"], s[name + ".bias"] = (o, i), (o,)

    def ln(name, d):
        s[name + ".weight"], s[name + ".bias"] = (d,), (d,)

    for i in range(enc_depth):
        p = f"enc_blocks.{i}."
        ln(p + "norm1", enc_dim); lin(p + "attn.qkv", enc_dim, 3 * enc_dim); lin(p + "attn.proj", enc_dim, enc_dim)
        ln(p + "norm2", enc_dim)
        lin(p + "mlp.fc1", enc_dim, int(enc_dim * mlp_ratio)); lin(p + "mlp.fc2", int(enc_dim * mlp_ratio), enc_dim)
    ln("enc_norm", enc_dim)
    lin("decoder_embed", enc_dim, dec_dim)
    for i in range(dec_depth):
        p = f"dec_blocks.{i}."
        ln(p + "norm1", dec_dim); lin(p + "attn.qkv", dec_dim, 3 * dec_dim); lin(p + "attn.proj", dec_dim, dec_dim)
        for n in ("projq", "projk", "projv", "proj"):
            lin(p + "cross_attn." + n, dec_dim, dec_dim)
        for n in ("norm2", "norm3", "norm_y"):
            ln(p + n, dec_dim)
        lin(p + "mlp.fc1", dec_dim, int(dec_dim * mlp_ratio)); lin(p + "mlp.fc2", int(dec_dim * mlp_ratio), dec_dim)
    ln("dec_norm", dec_dim)
    return s


def tiny_croco_shapes(cfg, n_tokens):
    """CroCo shapes for the tiny backbone (its mlp dims are not 4x, so patch them in)."""
    s = croco_backbone_shapes(cfg.enc_dim, cfg.enc_depth, cfg.dec_dim, cfg.dec_depth,
                              n_tokens=n_tokens, cosine=cfg.pos_embed == "cosine")
    for name in list(s):
        blk = "enc" if name.startswith("enc_blocks") else "dec"
        dim, mlp = (cfg.enc_dim, cfg.enc_mlp_dim) if blk == "enc" else (cfg.dec_dim, cfg.dec_mlp_dim)
        if ".mlp.fc1.weight" in name:
            s[name] = (mlp, dim)
        elif ".mlp.fc1.bias" in name:
            s[name] = (mlp,)
        elif ".mlp.fc2.weight" in name:
            s[name] = (dim, mlp)
    return s


def head_and_adapter_names(cfg):
    names = {"pose_head.fc1.weight", "pose_head.fc1.bias", "pose_head.fc2.weight", "pose_head.fc2.bias"}
    if cfg.adapter_dim:
        for blk, depth in (("enc_blocks", cfg.enc_depth), ("dec_blocks", cfg.dec_depth)):
            for i in range(depth):
                for p in ("down_proj", "up_proj"):
                    names |= {f"{blk}.{i}.adapter.{p}.weight", f"{blk}.{i}.adapter.{p}.bias"}
    if cfg.depth_head == "linear":
        return names | {"depth_head.proj.weight", "depth_head.proj.bias"}
    for i in range(4):
        names |= {f"depth_head.act_postprocess.{i}.0.weight", f"depth_head.act_postprocess.{i}.0.bias"}
        if i != 2:
            names |= {f"depth_head.act_postprocess.{i}.1.weight", f"depth_head.act_postprocess.{i}.1.bias"}
    for k in range(1, 5):
        names.add(f"depth_head.scratch.layer{k}_rn.weight")
        units = (2,) if k == 4 else (1, 2)
        for u in units:
            for c in (1, 2):
                names |= {f"depth_head.scratch.refinenet{k}.resConfUnit{u}.conv{c}.{t}" for t in ("weight", "bias")}
        names |= {f"depth_head.scratch.refinenet{k}.out_conv.weight", f"depth_head.scratch.refinenet{k}.out_conv.bias"}
    for j in (0, 2, 4):
        names |= {f"depth_head.head.{j}.weight", f"depth_head.head.{j}.bias"}
    return names


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("pos", POS_EMBEDS)
def test_state_dict_names_are_exactly_crocos(variant, pos):
    cfg = tiny(variant, pos_embed=pos)
    sd = CroCoDVO(cfg).state_dict()
    backbone = tiny_croco_shapes(cfg, cfg.num_patches)
    expected = set(backbone) | head_and_adapter_names(cfg)
    assert set(sd) == expected, (sorted(set(sd) - expected), sorted(expected - set(sd)))
    for name, shape in backbone.items():
        assert tuple(sd[name].shape) == shape, name


def test_dpt_hook_dims_follow_enc_or_dec():
    cfg = tiny("dvo+dpt", enc_dim=28, enc_heads=2, dpt_hooks=(1, 3, 4, 7))
    sd = CroCoDVO(cfg).state_dict()
    in_dims = [sd[f"depth_head.act_postprocess.{i}.0.weight"].shape[1] for i in range(4)]
    assert in_dims == [28, 28, cfg.dec_dim, cfg.dec_dim]
    assert sd["depth_head.act_postprocess.0.1.weight"].shape[2:] == (4, 4)
    assert sd["depth_head.act_postprocess.1.1.weight"].shape[2:] == (2, 2)
    assert sd["depth_head.act_postprocess.3.1.weight"].shape[2:] == (3, 3)


def test_variants_set_hooks_and_adapters():
    assert get_config("crocodvo-base", "dvo+dpt+ad").dpt_hooks == (13, 15, 17, 19)
    assert get_config("crocodvo-base", "dvo-dpt(e)").dpt_hooks == (2, 5, 8, 11)
    assert get_config("crocodvo-base", "dvo").depth_head == "linear"
    assert get_config("crocodvo-base", "dvo+dpt").adapter_dim == 0
    assert get_config("crocodvo-base", "dvo+ad").adapter_dim == 32


# ---- positional embeddings ----------------------------------------------------------------
def test_cosine_pos_embed_matches_independent_formula():
    dim, gh, gw = 16, 3, 5
    emb = cosine_pos_embed_2d(dim, gh, gw)
    assert emb.shape == (gh * gw, dim) and emb.dtype == torch.float32
    q = dim // 4
    ref = np.zeros((gh * gw, dim))
    for t in range(gh * gw):
        row, col = divmod(t, gw)
        for k in range(q):
            w = 10000.0 ** (-k / q)
            ref[t, k], ref[t, q + k] = math.sin(col * w), math.cos(col * w)
            ref[t, 2 * q + k], ref[t, 3 * q + k] = math.sin(row * w), math.cos(row * w)
    np.testing.assert_allclose(emb.numpy(), ref, rtol=0, atol=1e-7)


def test_patch_positions_row_major():
    pos = patch_positions(3, 4)
    assert pos.dtype == torch.long
    assert pos[6].tolist() == [1, 2] and pos[11].tolist() == [2, 3] and pos.shape == (12, 2)


def test_rope_position_zero_is_identity():
    rope = RoPE2D(100.0, 1.0)
    x = torch.randn(2, 3, 4, 16)
    out = rope(x, torch.zeros(4, 2, dtype=torch.long))
    assert torch.equal(out, x)


def test_rope_is_relative():
    """q.k depends only on the position difference when both move by the same offset."""
    rope = RoPE2D(100.0, 1.0)
    torch.manual_seed(0)
    q, k = torch.randn(1, 2, 1, 16, dtype=torch.float64), torch.randn(1, 2, 1, 16, dtype=torch.float64)

    def dot(pq, pk):
        return (rope(q, torch.tensor([pq])) * rope(k, torch.tensor([pk]))).sum(-1)

    base = dot((1, 2), (3, 0))
    shifted = dot((1 + 4, 2 + 7), (3 + 4, 0 + 7))
    torch.testing.assert_close(base, shifted)
    assert not torch.allclose(base, dot((1, 2), (3, 1)))  # a different offset changes it


def test_rope_matches_explicit_rotation():
    """Rows rotate the first half, columns the second; pairs (i, i + d/2), inv_freq f0/base^(2i/d)."""
    base, f0, hd = 100.0, 0.5, 8
    rope = RoPE2D(base, f0)
    x = torch.randn(1, 1, 1, hd, dtype=torch.float64)
    row, col = 3, 5
    out = rope(x, torch.tensor([[row, col]]))[0, 0, 0]
    ref = x[0, 0, 0].clone()
    d = hd // 2
    for off, p in ((0, row), (d, col)):
        for i in range(d // 2):
            a = p * f0 / base ** (2 * i / d)
            u, v = x[0, 0, 0, off + i], x[0, 0, 0, off + i + d // 2]
            ref[off + i] = u * math.cos(a) - v * math.sin(a)
            ref[off + i + d // 2] = v * math.cos(a) + u * math.sin(a)
    torch.testing.assert_close(out, ref)


# ---- blocks -------------------------------------------------------------------------------
def test_attention_qkv_layout_and_scale():
    torch.manual_seed(0)
    attn = Attention(8, 2)
    x = torch.randn(1, 5, 8)
    w, b = attn.qkv.weight, attn.qkv.bias
    out = torch.zeros(5, 8)
    for h in range(2):  # rows ordered q | k | v, heads contiguous in each
        sl = slice(4 * h, 4 * h + 4)
        q = x[0] @ w[0:8][sl].T + b[0:8][sl]
        k = x[0] @ w[8:16][sl].T + b[8:16][sl]
        v = x[0] @ w[16:24][sl].T + b[16:24][sl]
        out[:, sl] = torch.softmax(q @ k.T / 2.0, dim=-1) @ v
    torch.testing.assert_close(attn(x)[0], attn.proj(out))


def test_encoder_block_adapter_reads_x_before_mlp_residual():
    torch.manual_seed(0)
    blk = EncoderBlock(8, 2, 12, 1e-6, adapter_dim=3, adapter_scale=0.3)
    for p in blk.parameters():
        torch.nn.init.normal_(p, std=0.5)
    x = torch.randn(2, 4, 8)
    h = x + blk.attn(blk.norm1(x))
    ad = 0.3 * blk.adapter.up_proj(torch.relu(blk.adapter.down_proj(h)))
    torch.testing.assert_close(blk(x), h + blk.mlp(blk.norm2(h)) + ad)


def test_decoder_block_maths_and_memory_unchanged():
    torch.manual_seed(0)
    blk = DecoderBlock(8, 2, 12, 1e-6)
    for p in blk.parameters():
        torch.nn.init.normal_(p, std=0.5)
    x, y = torch.randn(1, 4, 8), torch.randn(1, 6, 8)
    out, y_out = blk(x, y)
    assert y_out is y
    h = x + blk.attn(blk.norm1(x))
    m = blk.norm_y(y)
    h = h + blk.cross_attn(blk.norm2(h), m, m)
    torch.testing.assert_close(out, h + blk.mlp(blk.norm3(h)))


# ---- heads and the whole model ------------------------------------------------------------
def test_dpt_output_at_input_resolution_on_odd_grid():
    cfg = tiny("dvo+dpt")
    assert (cfg.grid_w, cfg.grid_h) == (7, 5)
    a, b = random_images(cfg, 2)
    out = random_model(cfg)(a, b)
    assert out.logits.shape == (1, 1, 80, 112) and out.depth.shape == (1, 1, 80, 112)


def test_linear_head_unpatchifies():
    cfg = tiny("dvo")
    model = CroCoDVO(cfg)
    head = model.depth_head
    with torch.no_grad():  # output j of a token = its feature 0 * 1000 + j
        head.proj.weight.zero_()
        head.proj.weight[:, 0] = 1000.0
        head.proj.bias.copy_(torch.arange(256.0))
    tokens = torch.zeros(1, cfg.num_patches, cfg.dec_dim)
    tokens[0, :, 0] = torch.arange(float(cfg.num_patches))
    out = head(tokens, cfg.grid_h, cfg.grid_w)[0, 0]
    gy, gx, py, px = 3, 5, 7, 11
    assert out[gy * 16 + py, gx * 16 + px].item() == (gy * cfg.grid_w + gx) * 1000 + py * 16 + px


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("pos", POS_EMBEDS)
def test_forward_all_variants(variant, pos):
    cfg = tiny(variant, pos_embed=pos)
    model = random_model(cfg)
    a, b = random_images(cfg, 2)
    with torch.no_grad():
        out = model(a, b)
    assert out.depth.shape == (1, 1, cfg.img_height, cfg.img_width)
    assert out.pose6.shape == (1, 6) and out.pose.shape == (1, 4, 4)
    assert torch.isfinite(out.depth).all()
    assert out.depth.min() >= cfg.min_depth * (1 - 1e-5) and out.depth.max() <= cfg.max_depth * (1 + 1e-5)
    assert out.logits.std() > 0.1  # random weights give a non-constant map
    torch.testing.assert_close(out.pose, pose6_to_matrix(out.pose6))
    depth = 1.0 / (1 / cfg.max_depth + (1 / cfg.min_depth - 1 / cfg.max_depth) * torch.sigmoid(out.logits))
    torch.testing.assert_close(out.depth, depth)


def test_depth_uses_prev_frame_only_through_the_decoder():
    """Decoder-fed heads see the other frame; DPT(E) (encoder hooks only) does not."""
    for variant, depends in (("dvo+dpt", True), ("dvo", True), ("dvo-dpt(e)", False)):
        cfg = tiny(variant)
        model = random_model(cfg)
        a, b, c = random_images(cfg, 3)
        with torch.no_grad():
            d1, d2 = model(a, b).logits, model(a, c).logits
        assert (not torch.allclose(d1, d2)) == depends, variant


def test_dpt_hooks_index_encoder_then_decoder_outputs():
    cfg = tiny("dvo+dpt", dpt_hooks=(0, 3, 4, 7))
    model = random_model(cfg)
    a, b = random_images(cfg, 2)
    seen = []
    model.depth_head.register_forward_pre_hook(lambda mod, args: seen.append(args[0]))
    with torch.no_grad():
        model(a, b)
        enc_a, hooks_a = model.encode(a)
        enc_b, _ = model.encode(b)
        dec, hooks_d = model.decode(enc_a, enc_b)
    torch.testing.assert_close(hooks_a[-1], enc_a)      # last encoder hook after enc_norm
    torch.testing.assert_close(hooks_d[-1], dec)        # last decoder hook after dec_norm
    for got, want in zip(seen[0], [hooks_a[0], hooks_a[3], hooks_d[0], hooks_d[3]]):
        torch.testing.assert_close(got, want)


def test_pose_is_prev_first_mean_over_patches_and_scaled():
    cfg = tiny("dvo", pose_rot_scale=0.02, pose_trans_scale=0.03)
    model = random_model(cfg)
    a, b = random_images(cfg, 2)
    with torch.no_grad():
        out = model(a, b)
        ea, _ = model.encode(a)
        eb, _ = model.encode(b)
        ph = model.pose_head
        raw = ph.fc2(torch.relu(ph.fc1(torch.cat([eb, ea], -1)))).mean(1)
    want = raw * torch.tensor([0.02] * 3 + [0.03] * 3)
    torch.testing.assert_close(out.pose6, want)
    assert not torch.allclose(out.pose6, model(b, a).pose6)


def test_randomize_for_tests_is_deterministic_and_nontrivial():
    cfg = tiny("dvo+dpt+ad")
    m1, m2, m3 = random_model(cfg, 3), random_model(cfg, 3), random_model(cfg, 4)
    s1, s2, s3 = m1.state_dict(), m2.state_dict(), m3.state_dict()
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    assert not torch.equal(s1["enc_blocks.0.attn.qkv.weight"], s3["enc_blocks.0.attn.qkv.weight"])
    assert s1["enc_blocks.1.adapter.up_proj.weight"].abs().min() > 0
    assert (s1["enc_norm.weight"] - 1).abs().max() > 0.05
    a, b = random_images(cfg, 2, seed=9)
    logits = m1(a, b).logits
    assert 0.2 < logits.std() < 3 and logits.abs().max() < 12


def test_freeze_backbone_for_adapters():
    model = CroCoDVO(tiny("dvo+dpt+ad"))
    names = freeze_backbone_for_adapters(model)
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert trainable == set(names)
    assert "enc_blocks.0.adapter.down_proj.weight" in trainable and "pose_head.fc1.weight" in trainable
    assert "depth_head.head.4.weight" in trainable
    assert "enc_blocks.0.attn.qkv.weight" not in trainable and "patch_embed.proj.weight" not in trainable


def test_fresh_adapters_do_not_change_the_backbone():
    """AdaptFormer init: up_proj zero, so +Ad equals the plain model before training."""
    torch.manual_seed(0)
    plain, adapted = CroCoDVO(tiny("dvo")), CroCoDVO(tiny("dvo+ad"))
    adapted.load_state_dict(plain.state_dict(), strict=False)
    a, b = random_images(plain.cfg, 2)
    torch.testing.assert_close(plain(a, b).logits, adapted(a, b).logits)


# ---- geometry -----------------------------------------------------------------------------
def test_axis_angle_matches_matrix_exponential_and_is_orthonormal():
    g = torch.Generator().manual_seed(0)
    r = torch.randn(6, 3, generator=g, dtype=torch.float64)
    r[1] *= 1e-3
    r[2] = 0.0
    r[3] *= 3.0
    R = axis_angle_to_matrix(r)
    x, y, z = r.unbind(-1)
    o = torch.zeros_like(x)
    K = torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(-1, 3, 3)
    torch.testing.assert_close(R, torch.matrix_exp(K), atol=1e-12, rtol=0)
    eye = torch.eye(3, dtype=torch.float64).expand(6, 3, 3)
    torch.testing.assert_close(R @ R.transpose(1, 2), eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(torch.det(R), torch.ones(6, dtype=torch.float64))


def test_axis_angle_gradient_finite_at_zero():
    r = torch.zeros(2, 3, requires_grad=True)
    axis_angle_to_matrix(r)[:, 0, 1].sum().backward()
    assert torch.isfinite(r.grad).all()
    assert r.grad[0, 2].item() == pytest.approx(-1.0)  # dR01/dr_z = -1 at identity


def test_pose6_to_matrix_maps_cur_to_prev():
    pose6 = torch.tensor([[0.0, 0.0, math.pi / 2, 1.0, 2.0, 3.0]])
    T = pose6_to_matrix(pose6)[0]
    x_cur = torch.tensor([1.0, 0.0, 0.0, 1.0])
    torch.testing.assert_close(T @ x_cur, torch.tensor([1.0, 3.0, 3.0, 1.0]), atol=1e-6, rtol=0)
    assert T[3].tolist() == [0.0, 0.0, 0.0, 1.0]


# ---- preprocessing ------------------------------------------------------------------------
def test_images_to_tensor_normalises_and_handles_bgr():
    cfg = tiny("dvo")
    img = np.zeros((cfg.img_height, cfg.img_width, 3), np.uint8)
    img[..., 0], img[..., 2] = 255, 51
    x = images_to_tensor(img, cfg)
    assert x.shape == (1, 3, cfg.img_height, cfg.img_width) and x.dtype == torch.float32
    assert x[0, 0, 0, 0].item() == pytest.approx((1.0 - 0.485) / 0.229, rel=1e-6)
    assert x[0, 2, 0, 0].item() == pytest.approx((0.2 - 0.406) / 0.225, rel=1e-6)
    xb = images_to_tensor(img, cfg, bgr=True)
    assert xb[0, 2, 0, 0].item() == pytest.approx((1.0 - 0.406) / 0.225, rel=1e-6)


def test_images_to_tensor_resizes_bilinear_half_pixel():
    cfg = tiny("dvo")
    img = torch.randint(0, 256, (2, 40, 56, 3), dtype=torch.uint8)
    x = images_to_tensor(img, cfg)
    assert x.shape == (2, 3, 80, 112)
    rgb = img.permute(0, 3, 1, 2).float() / 255
    # x2 upsampling with align_corners=False: output pixel 1 = 0.75 * in[0] + 0.25 * in[1].
    want = 0.75 * rgb[:, :, 0, 0] + 0.25 * rgb[:, :, 0, 1]
    mean, std = torch.tensor(cfg.mean), torch.tensor(cfg.std)
    torch.testing.assert_close(x[:, :, 0, 1], (want - mean) / std)


# ---- checkpoints --------------------------------------------------------------------------
def fake_croco_ckpt(shapes, dec_dim, patch=16):
    """Distinct values per tensor and element (cheap to make even for ViT-B)."""
    sd = {n: (torch.arange(float(math.prod(s))) * 1e-7 + i).reshape(s) for i, (n, s) in enumerate(shapes.items())}
    sd["mask_token"] = torch.zeros(1, 1, dec_dim)
    sd["prediction_head.weight"] = torch.ones(patch * patch * 3, dec_dim)
    sd["prediction_head.bias"] = torch.zeros(patch * patch * 3)
    return sd


TINY_CROCO_KWARGS = dict(enc_embed_dim=24, enc_depth=4, enc_num_heads=2,
                         dec_embed_dim=24, dec_depth=4, dec_num_heads=3, pos_embed="RoPE100")


def tiny_layouts(sd):
    call = ("CroCoNet(enc_embed_dim=24, enc_depth=4, enc_num_heads=2, dec_embed_dim=24, "
            "dec_depth=4, dec_num_heads=3, pos_embed='RoPE100')")
    return {
        "croco_kwargs": {"model": sd, "croco_kwargs": dict(TINY_CROCO_KWARGS)},
        "args_namespace": {"model": sd, "args": argparse.Namespace(model=call, lr=1e-4)},
        "args_dict": {"model": sd, "args": {"model": call}},
    }


@pytest.mark.parametrize("layout", ["croco_kwargs", "args_namespace", "args_dict"])
def test_load_croco_backbone_layouts(layout):
    # mlp_ratio 4 -> 96-wide MLPs; resolution and heads from the DVO side.
    cfg_ref = tiny("dvo+dpt+ad", pos_embed="RoPE100", enc_mlp_dim=96, dec_mlp_dim=96)
    shapes = croco_backbone_shapes(24, 4, 24, 4, cosine=False)
    sd = fake_croco_ckpt(shapes, 24)
    ckpt = tiny_layouts(sd)[layout]
    kwargs = parse_croco_kwargs(ckpt)
    assert kwargs["enc_embed_dim"] == 24 and kwargs["pos_embed"] == "RoPE100" and kwargs["mlp_ratio"] == 4
    cfg = config_from_croco(kwargs, name="crocodvo-tiny", variant="dvo+dpt+ad", img_height=80, img_width=112,
                            dpt_layer_dims=(8, 12, 16, 20), dpt_feature_dim=8, dpt_last_dim=6,
                            adapter_dim=5, pose_hidden_dim=12)
    assert cfg == cfg_ref
    model = CroCoDVO(cfg)
    head_before = model.depth_head.head[4].weight.clone()
    report = load_croco_backbone(model, ckpt["model"])
    assert set(report.loaded) == set(shapes)
    assert report.ignored == ["mask_token", "prediction_head.bias", "prediction_head.weight"]
    msd = model.state_dict()
    assert all(torch.equal(msd[n], sd[n]) for n in shapes)
    assert torch.equal(model.depth_head.head[4].weight, head_before)


def test_load_croco_v1_defaults_layout():
    kwargs = parse_croco_kwargs({"model": {}})
    assert (kwargs["enc_embed_dim"], kwargs["enc_depth"], kwargs["enc_num_heads"]) == (768, 12, 12)
    assert (kwargs["dec_embed_dim"], kwargs["dec_depth"], kwargs["dec_num_heads"]) == (512, 8, 16)
    assert kwargs["pos_embed"] == "cosine" and kwargs["img_size"] == 224 and kwargs["patch_size"] == 16
    cfg = config_from_croco(kwargs, variant="dvo", img_height=64, img_width=48)
    assert (cfg.enc_mlp_dim, cfg.dec_mlp_dim, cfg.depth_head) == (3072, 2048, "linear")
    shapes = croco_backbone_shapes(768, 12, 512, 8, n_tokens=196)  # trained at 224x224
    sd = fake_croco_ckpt(shapes, 512)
    model = CroCoDVO(cfg)
    report = load_croco_backbone(model, {"model": sd})
    assert sorted(report.recomputed) == ["dec_pos_embed", "enc_pos_embed"]
    torch.testing.assert_close(model.enc_pos_embed, cosine_pos_embed_2d(768, 4, 3))
    assert torch.equal(model.enc_blocks[11].mlp.fc2.weight, sd["enc_blocks.11.mlp.fc2.weight"])


def test_load_croco_keeps_our_pos_embed_for_a_transposed_grid():
    cfg = tiny("dvo")  # 5 x 7 grid
    shapes = tiny_croco_shapes(cfg, cfg.num_patches)
    sd = fake_croco_ckpt(shapes, cfg.dec_dim)
    sd["enc_pos_embed"] = cosine_pos_embed_2d(cfg.enc_dim, 7, 5)  # same token count, other grid
    sd["dec_pos_embed"] = cosine_pos_embed_2d(cfg.dec_dim, 5, 7)  # our grid
    model = CroCoDVO(cfg)
    report = load_croco_backbone(model, sd)
    assert report.recomputed == ["enc_pos_embed"] and "dec_pos_embed" in report.loaded
    assert torch.equal(model.enc_pos_embed, cosine_pos_embed_2d(cfg.enc_dim, 5, 7))


def rope_tiny_ckpt():
    cfg = tiny("dvo", pos_embed="RoPE100")
    return cfg, fake_croco_ckpt(tiny_croco_shapes(cfg, cfg.num_patches), cfg.dec_dim)


def test_load_croco_rejects_missing_tensor():
    cfg, sd = rope_tiny_ckpt()
    del sd["dec_blocks.2.cross_attn.projk.bias"]
    with pytest.raises(ValueError, match=r"dec_blocks\.2\.cross_attn\.projk\.bias"):
        load_croco_backbone(CroCoDVO(cfg), sd)
    report = load_croco_backbone(CroCoDVO(cfg), sd, strict=False)
    assert report.missing == ["dec_blocks.2.cross_attn.projk.bias"]


def test_load_croco_rejects_unexpected_tensor():
    cfg, sd = rope_tiny_ckpt()
    sd["enc_blocks.0.attn.extra"] = torch.zeros(3)
    with pytest.raises(ValueError, match=r"unexpected enc_blocks\.0\.attn\.extra"):
        load_croco_backbone(CroCoDVO(cfg), sd)


def test_load_croco_rejects_misshaped_tensor():
    cfg, sd = rope_tiny_ckpt()
    sd["enc_blocks.1.mlp.fc1.weight"] = torch.zeros(41, 24)
    with pytest.raises(ValueError, match=r"enc_blocks\.1\.mlp\.fc1\.weight \(checkpoint \[41, 24\]"):
        load_croco_backbone(CroCoDVO(cfg), sd, strict=False)


def test_load_croco_rejects_pos_embed_mode_mismatch():
    cfg, sd = rope_tiny_ckpt()
    with pytest.raises(ValueError, match=r"missing enc_pos_embed.*RoPE"):
        load_croco_backbone(CroCoDVO(cfg.replace(pos_embed="cosine")), sd)


def test_parse_croco_kwargs_refuses_code():
    with pytest.raises(ValueError, match="enc_depth"):
        parse_croco_kwargs({"args": {"model": "CroCoNet(enc_depth=__import__('os').getpid())"}})


def test_config_from_croco_rejects_contradiction():
    with pytest.raises(ValueError, match="enc_dim"):
        config_from_croco({}, enc_dim=64)


def test_training_checkpoint_roundtrip(tmp_path):
    cfg = tiny("dvo+dpt")
    model = random_model(cfg, 5)
    path = tmp_path / "ckpt.pth"
    save_training_checkpoint(path, model, cfg, epoch=3)
    cfg2, sd, ckpt = load_training_checkpoint(path)
    assert cfg2 == cfg and ckpt["epoch"] == 3
    model2 = CroCoDVO(cfg2)
    model2.load_state_dict(sd)
    a, b = random_images(cfg, 2)
    assert torch.equal(model(a, b).depth, model2(a, b).depth)


# ---- streams ------------------------------------------------------------------------------
def test_run_stream_first_frame_identity_then_pairs():
    cfg = tiny("dvo+dpt+ad")
    model = random_model(cfg)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (cfg.img_height, cfg.img_width, 3), dtype=np.uint8) for _ in range(3)]
    outs = run_stream(model, frames, cfg)
    assert len(outs) == 3
    assert torch.equal(outs[0].pose6, torch.zeros(1, 6)) and torch.equal(outs[0].pose, torch.eye(4)[None])
    x = [images_to_tensor(f, cfg) for f in frames]
    with torch.no_grad():
        self_pair = model(x[0], x[0])
        pair = model(x[2], x[1])
    torch.testing.assert_close(outs[0].depth, self_pair.depth)
    torch.testing.assert_close(outs[2].depth, pair.depth)
    torch.testing.assert_close(outs[2].pose6, pair.pose6)
    assert not torch.allclose(outs[2].pose6, torch.zeros(1, 6))
