"""CroCo pretraining objective (crocodvo.pretrain): names, masking, loss, a few steps."""
import torch

from crocodvo import CroCoDVO, get_config
from crocodvo.checkpoint import config_from_croco, load_croco_backbone, parse_croco_kwargs
from crocodvo.pretrain import (CroCoPretrainNet, patchify, random_masks, save_pretrain_checkpoint,
                               unpatchify)
from crocodvo.safe_load import load_checkpoint


def tiny():
    # crocodvo-tiny with one MLP ratio, so croco_kwargs can describe it
    return get_config("crocodvo-tiny", "dvo+dpt", enc_mlp_dim=48, dec_mlp_dim=48)


def test_patchify_order_and_roundtrip():
    img = torch.arange(2 * 3 * 32 * 48, dtype=torch.float32).reshape(2, 3, 32, 48)
    p = patchify(img, 16)
    assert p.shape == (2, 6, 768)
    # patch 4 = grid row 1, col 1; value 5 = pixel (0, 1) channel 2 (channels fastest)
    assert p[1, 4, 5].item() == img[1, 2, 16, 17].item()
    assert torch.equal(unpatchify(p, 16, 32, 48), img)


def test_masks_have_exact_ratio():
    m = random_masks(3, 35, 0.9, torch.Generator().manual_seed(0))
    assert m.shape == (3, 35) and m.sum(1).tolist() == [31, 31, 31]
    assert not torch.equal(m[0], m[1])


def test_state_dict_names_are_crocos_and_load_into_crocodvo(tmp_path):
    net = CroCoPretrainNet(tiny())
    names = set(net.state_dict())
    assert "mask_token" in names and {"prediction_head.weight", "prediction_head.bias"} <= names
    assert net.prediction_head.weight.shape == (16 * 16 * 3, 24) and net.mask_token.shape == (1, 1, 24)
    assert not any(".adapter." in n or n.startswith(("depth_head", "pose_head")) for n in names)
    path = tmp_path / "croco.pth"
    save_pretrain_checkpoint(str(path), net)
    ck = load_checkpoint(path)
    cfg = config_from_croco(parse_croco_kwargs(ck), variant="dvo+dpt+ad", img_height=80, img_width=112,
                            adapter_dim=5)
    model = CroCoDVO(cfg)
    rep = load_croco_backbone(model, ck)  # strict
    assert set(rep.ignored) == {"mask_token", "prediction_head.weight", "prediction_head.bias"}
    assert torch.equal(model.enc_blocks[1].attn.qkv.weight, net.enc_blocks[1].attn.qkv.weight)


def test_loss_is_masked_mse_and_visible_patches_do_not_matter():
    torch.manual_seed(0)
    net = CroCoPretrainNet(tiny()).eval()
    a, b = torch.randn(2, 3, 80, 112), torch.randn(2, 3, 80, 112)
    masks = random_masks(2, net.cfg.num_patches, 0.9, torch.Generator().manual_seed(1))
    pred, _, loss = net(a, b, masks=masks)
    per = ((pred - patchify(a, 16)) ** 2).mean(-1)
    assert torch.allclose(loss, per[masks].mean(), rtol=1e-5)
    # changing a visible patch's pixels changes the encoder input but not the loss' targets:
    # changing a masked patch's pixels changes only the target
    a2 = a.clone()
    gy, gx = divmod(int(masks[0].nonzero()[0]), net.cfg.grid_w)
    a2[0, :, gy * 16:(gy + 1) * 16, gx * 16:(gx + 1) * 16] += 1.0
    pred2, _, _ = net(a2, b, masks=masks)
    assert torch.allclose(pred, pred2, atol=1e-6)  # masked pixels are never seen
    _, _, loss_norm = CroCoPretrainNet(tiny(), norm_pix_loss=True).eval()(a, b, masks=masks)
    assert torch.isfinite(loss_norm)


def test_a_few_steps_reduce_the_loss_on_a_fixed_batch():
    torch.manual_seed(0)
    net = CroCoPretrainNet(tiny())
    g = torch.Generator().manual_seed(0)
    base = torch.nn.functional.interpolate(torch.rand(2, 3, 10, 14, generator=g), size=(80, 112),
                                           mode="bilinear", align_corners=False)
    img1, img2 = base, base.roll(8, dims=3)
    masks = random_masks(2, net.cfg.num_patches, 0.9, torch.Generator().manual_seed(2))
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3)
    losses = []
    for _ in range(12):
        _, _, loss = net(img1, img2, masks=masks)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses
