"""dvo_bench's analytic FLOP count (bench/flops.cc) against an independent count: forward hooks on
every nn.Linear / nn.Conv2d / nn.ConvTranspose2d of the PyTorch model plus the attention products
(crocodvo.layers._attend wrapped), each multiply-add = 2 FLOP, split by the module that ran it.

The PyTorch forward is the pair model (both frames encoded); dvo_bench --flops-only reports both
that ("peer_pair") and one stream frame ("stream_frame": one encoder pass and one decoder_embed).
dvo_bench is found at $DVO_BENCH or build/bench/dvo_bench (scripts/build.sh builds it).
"""
import json
import os
import subprocess
import sys

import pytest
import torch
from torch import nn

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
for _p in (os.path.join(ROOT, "models"), os.path.join(ROOT, "converter")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import crocodvo.layers as layers  # noqa: E402
from crocodvo.checkpoint import save_training_checkpoint  # noqa: E402
from crocodvo.config import get_config  # noqa: E402
from crocodvo.model import CroCoDVO, randomize_for_tests  # noqa: E402
from dvo_convert import convert  # noqa: E402


def dvo_bench_path():
    path = os.environ.get("DVO_BENCH") or os.path.join(ROOT, "build", "bench", "dvo_bench")
    if not os.path.exists(path):
        pytest.fail(f"dvo_bench is not built ({path}; build with scripts/build.sh, or set DVO_BENCH)")
    return path


CATEGORIES = (("patch_embed", "patch_embed"), ("enc_blocks", "encoder"), ("decoder_embed", "decoder_embed"),
              ("dec_blocks", "decoder"), ("depth_head", "depth_head"), ("pose_head", "pose_head"))


def category(name):
    for prefix, cat in CATEGORIES:
        if name == prefix or name.startswith(prefix + "."):
            return cat
    raise AssertionError(f"uncounted module {name}")


def torch_pair_flops(model, cfg):
    """FLOP per category of model(cur, prev), counted from the tensors the layers actually saw."""
    counts = {cat: 0 for _, cat in CATEGORIES}
    current = []  # the category of the innermost top-level block running

    def linear_hook(name):
        def hook(m, inp, out):
            rows = inp[0].numel() // m.in_features
            counts[category(name)] += 2 * rows * m.in_features * m.out_features
        return hook

    def conv_hook(name):
        def hook(m, inp, out):
            kh, kw = m.kernel_size
            if isinstance(m, nn.ConvTranspose2d):  # each input value meets kh*kw*Cout weights
                counts[category(name)] += 2 * inp[0].numel() * m.out_channels * kh * kw // m.groups
            else:  # each output value sums Cin*kh*kw products
                counts[category(name)] += 2 * out.numel() * (m.in_channels // m.groups) * kh * kw
        return hook

    def enter(name):
        def pre(m, inp):
            current.append(category(name))
        return pre

    def leave(m, inp, out):
        current.pop()

    handles = []
    for name, m in model.named_modules():
        if isinstance(m, nn.Linear):
            handles.append(m.register_forward_hook(linear_hook(name)))
        elif isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            handles.append(m.register_forward_hook(conv_hook(name)))
        if name.count(".") == 1 and name.startswith(("enc_blocks.", "dec_blocks.")):
            handles.append(m.register_forward_pre_hook(enter(name)))
            handles.append(m.register_forward_hook(leave))

    original = layers._attend

    def attend(q, k, v, scale):  # [B, heads, Nq, hd] x [B, heads, Nk, hd]
        b, h, nq, d = q.shape
        nk = k.shape[2]
        counts[current[-1]] += 2 * b * h * nq * nk * d + 2 * b * h * nq * nk * v.shape[3]
        return original(q, k, v, scale)

    layers._attend = attend
    try:
        g = torch.Generator().manual_seed(0)
        cur = torch.randn(1, 3, cfg.img_height, cfg.img_width, generator=g)
        prev = torch.randn(1, 3, cfg.img_height, cfg.img_width, generator=g)
        with torch.no_grad():
            model(cur, prev)
    finally:
        layers._attend = original
        for hd in handles:
            hd.remove()
    return counts


def refinenet4_crop_correction(cfg):
    """PyTorch runs refinenet4's 1x1 out_conv on the 2*ceil(g/2) map before cropping it to the grid;
    the runtime (and flops.cc) only on the cropped window. Zero for even grids."""
    if cfg.depth_head != "dpt":
        return 0
    gh, gw = cfg.grid_h, cfg.grid_w
    up = (2 * ((gh + 1) // 2)) * (2 * ((gw + 1) // 2))
    return 2 * (up - gh * gw) * cfg.dpt_feature_dim ** 2


def bench_flops(tmp_path, model, cfg):
    ckpt = tmp_path / f"{cfg.name}.pth"
    save_training_checkpoint(str(ckpt), model, cfg)
    dvo = tmp_path / f"{cfg.name}.dvo"
    convert(str(ckpt), str(dvo))
    r = subprocess.run([dvo_bench_path(), "--model", str(dvo), "--flops-only"], capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout)


@pytest.mark.parametrize("name,variant", [
    ("crocodvo-tiny", "dvo+dpt+ad"),   # odd 7x5 grid: the crop correction applies
    ("crocodvo-tiny", "dvo"),          # linear head
    ("crocodvo-tiny", "dvo-dpt(e)"),   # encoder hooks: no decoder
    ("crocodvo-small", "dvo+dpt+ad"),  # even grid, adapters
])
def test_flop_count_matches_torch_hooks(tmp_path, name, variant):
    cfg = get_config(name, variant)
    model = randomize_for_tests(CroCoDVO(cfg), 0).eval()
    want = torch_pair_flops(model, cfg)
    want["depth_head"] -= refinenet4_crop_correction(cfg)
    got = bench_flops(tmp_path, model, cfg)["flop_breakdown"]  # exact integers
    pair, frame = got["peer_pair"], got["stream_frame"]
    assert {cat: pair[cat] for cat in want} == want
    assert pair["total"] == sum(want.values())
    # A stream frame: one encoder pass and one decoder_embed, the rest as in the pair.
    for cat in ("patch_embed", "encoder", "decoder_embed"):
        assert 2 * frame[cat] == pair[cat], cat
    for cat in ("decoder", "depth_head", "pose_head"):
        assert frame[cat] == pair[cat], cat
    if variant == "dvo-dpt(e)":
        assert want["decoder"] == 0 and pair["decoder"] == 0 and pair["decoder_embed"] == 0


def test_vit_base_encoder_hand_count():
    """The figure docs quote: ViT-B/16 at 320x256 (320 tokens) is ~58 GFLOP per encoder pass.
    Hand count of one block: 2N(4D^2 + 2DM) + 4N^2 D with N=320, D=768, M=3072, times 12 blocks."""
    n, d, m = 320, 768, 3072
    per_block = 2 * n * (4 * d * d + 2 * d * m) + 4 * n * n * d
    assert 12 * per_block / 1e9 == pytest.approx(58.1, abs=0.1)
    # The same count from the hooks on a ViT-B encoder block (no DPT, no adapters: just blocks).
    blk = layers.EncoderBlock(d, 12, m, 1e-6)
    counts = {"n": 0}

    def lin(mod, inp, out):
        counts["n"] += 2 * (inp[0].numel() // mod.in_features) * mod.in_features * mod.out_features

    for mod in blk.modules():
        if isinstance(mod, nn.Linear):
            mod.register_forward_hook(lin)
    with torch.no_grad():
        blk(torch.zeros(1, n, d))
    assert counts["n"] + 4 * n * n * d == per_block
