"""A video stream through the model, with the C++ runtime's semantics (the reference for
the session tests): every frame is encoded once and its tokens reused for the next pair.

Frame 0 has no previous frame: it is decoded against itself and its pose is the identity
(pose6 zeros, pose eye). Frame i > 0 is forward(cur=frame i, prev=frame i-1).
"""
from __future__ import annotations

from typing import List, Sequence

import numpy as np
import torch

from .config import DVOConfig
from .model import CroCoDVO, DVOOutput
from .preprocess import images_to_tensor


def first_frame_output(model: CroCoDVO, enc: torch.Tensor, hooks: List[torch.Tensor]) -> DVOOutput:
    """Depth of a frame decoded against itself, with the identity pose."""
    out = model.forward_tokens(enc, hooks, enc)
    b = enc.shape[0]
    pose6 = torch.zeros(b, 6, dtype=enc.dtype, device=enc.device)
    pose = torch.eye(4, dtype=enc.dtype, device=enc.device).expand(b, 4, 4).clone()
    return out._replace(pose6=pose6, pose=pose)


def run_stream(model: CroCoDVO, frames_uint8: Sequence[np.ndarray], cfg: DVOConfig,
               bgr: bool = False) -> List[DVOOutput]:
    """One DVOOutput (batch 1) per frame; frames are uint8 [H,W,3], resized if needed."""
    outputs: List[DVOOutput] = []
    prev_enc = None
    with torch.no_grad():
        for frame in frames_uint8:
            img = images_to_tensor(frame, cfg, bgr=bgr).to(next(model.parameters()).device)
            enc, hooks = model.encode(img)
            if prev_enc is None:
                outputs.append(first_frame_output(model, enc, hooks))
            else:
                outputs.append(model.forward_tokens(enc, hooks, prev_enc))
            prev_enc = enc
    return outputs
