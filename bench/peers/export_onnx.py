#!/usr/bin/env -S /usr/bin/python3
"""Exports a CroCo-DVO checkpoint to ONNX in pair form, what ONNX Runtime runs in the comparison,
and in stream form (export_stream: an encoder graph and a decoder + heads graph, so a caller that
keeps the previous frame's tokens encodes once per frame, as the runtime does).

    export_onnx.py CHECKPOINT.pth --res 320x256 -o model.onnx [--opset 17]

Inputs `cur` and `prev`: normalised images [1, 3, H, W] (the preprocessing is outside the graph);
outputs `depth` [1, 1, H, W] and `pose6` [1, 6]. Both frames go through the encoder (the pair
model: CroCoDVO.forward), the decoder reads cur against prev. torch.onnx.export, constant folding
on, so every Linear weight is a constant initializer (the int8 rewrite of quantize_onnx.py looks
for those). The ONNX output is checked against PyTorch by make_models.py (it needs ONNX Runtime).
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import peerlib  # noqa: E402

DEFAULT_OPSET = 17


def pair_module(model):
    import torch

    class Pair(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, cur, prev):
            out = self.m(cur, prev)
            return out.depth, out.pose6

    return Pair(model).eval()


def encoder_hooks(cfg):
    """The encoder blocks whose outputs the depth head reads (dpt_hooks below enc_depth)."""
    return [] if cfg.depth_head == "linear" else [i for i in cfg.dpt_hooks if i < cfg.enc_depth]


def stream_modules(model):
    """The model split where a stream reuses work: the encoder graph (one image -> its tokens and
    the encoder hooks the depth head reads) and the decoder graph (the current frame's tokens and
    hooks, the previous frame's tokens -> depth, pose6), CroCoDVO.forward_tokens."""
    import torch
    cfg = model.cfg
    hooks = encoder_hooks(cfg)

    class Encoder(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, img):
            x, h = self.m.encode(img)
            return (x, *[h[i] for i in hooks])

    class Decoder(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, enc_cur, enc_prev, *hook_values):
            h = [None] * cfg.enc_depth
            for i, v in zip(hooks, hook_values):
                h[i] = v
            out = self.m.forward_tokens(enc_cur, h, enc_prev)
            return out.depth, out.pose6

    return Encoder(model).eval(), Decoder(model).eval(), hooks


def export_stream(model, cfg, encoder_path: str, decoder_path: str, opset: int = DEFAULT_OPSET) -> None:
    """The two graphs of stream_modules: inputs `img` -> outputs `tokens`, `hook{i}`; inputs
    `enc_cur`, `enc_prev`, `hook{i}` -> outputs `depth`, `pose6`."""
    import warnings

    import torch
    enc, dec, hooks = stream_modules(model)
    cur, prev = peerlib.make_inputs(cfg.img_width, cfg.img_height, seed=123)
    hook_names = [f"hook{i}" for i in hooks]
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(enc, (cur,), encoder_path, input_names=["img"], output_names=["tokens"] + hook_names,
                          opset_version=opset, do_constant_folding=True)
        t_cur = enc(cur)
        t_prev = enc(prev)[0]
        torch.onnx.export(dec, (t_cur[0], t_prev, *t_cur[1:]), decoder_path,
                          input_names=["enc_cur", "enc_prev"] + hook_names, output_names=["depth", "pose6"],
                          opset_version=opset, do_constant_folding=True)


def export(model, cfg, path: str, opset: int = DEFAULT_OPSET) -> None:
    import warnings

    import torch

    cur, prev = peerlib.make_inputs(cfg.img_width, cfg.img_height, seed=123)
    # The tracer's warnings (the input-shape check, constant tensors) concern other input shapes;
    # the graph is exported for exactly this one, and checked against PyTorch afterwards.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(pair_module(model), (cur, prev), path, input_names=["cur", "prev"],
                          output_names=["depth", "pose6"], opset_version=opset, do_constant_folding=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--res", required=True, help="WxH, e.g. 320x256")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET)
    args = p.parse_args(argv)
    w, h = peerlib.parse_res(args.res)
    cfg, model = peerlib.load_model_at(args.checkpoint, w, h)
    export(model, cfg, args.output, args.opset)
    print(f"export_onnx: wrote {args.output} ({cfg.name} {cfg.variant} {w}x{h}, opset {args.opset}, "
          f"{os.path.getsize(args.output) / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
