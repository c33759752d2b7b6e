"""A video stream through the model, with the C++ runtime's semantics (the reference for
the session tests): every frame is encoded once and its tokens reused for the next pair.

Frame 0 has no previous frame: it is decoded against itself and its pose is the identity
(pose6 zeros, pose eye). Frame i > 0 is forward(cur=frame i, prev=frame i-1).

refine (crocodvo.pose_refine.Intrinsics at the model's resolution): the runtime's pose_refine
option, the pose head's pose corrected by photometric Gauss-Newton on the frame's depth, from the
best of the head's pose, the identity and the previous frame's refined pose.

symmetric: the runtime's pose_symmetric option (its default; the paper's head is symmetric=False,
this function's default, which the golden files hold): the head also runs on the reversed pair
and the pose is (pose6(prev, cur) - pose6(cur, prev)) / 2, so a frame pushed twice gives the
identity and (b, a) the inverse of (a, b)'s rotation.
"""
from __future__ import annotations

from typing import List, Optional, Sequence

import numpy as np
import torch

from .config import DVOConfig
from .model import CroCoDVO, DVOOutput
from .preprocess import images_to_tensor


class RefinedOutput(DVOOutput):
    """A DVOOutput with the refinement's pose confidence."""

    def __new__(cls, out: DVOOutput, pose_confidence: float):
        self = super().__new__(cls, *out)
        self.pose_confidence = pose_confidence
        return self


def first_frame_output(model: CroCoDVO, enc: torch.Tensor, hooks: List[torch.Tensor]) -> DVOOutput:
    """Depth of a frame decoded against itself, with the identity pose."""
    out = model.forward_tokens(enc, hooks, enc)
    b = enc.shape[0]
    pose6 = torch.zeros(b, 6, dtype=enc.dtype, device=enc.device)
    pose = torch.eye(4, dtype=enc.dtype, device=enc.device).expand(b, 4, 4).clone()
    return out._replace(pose6=pose6, pose=pose)


def symmetric_pose(model: CroCoDVO, out: DVOOutput, enc: torch.Tensor, prev_enc: torch.Tensor) -> DVOOutput:
    """out with the antisymmetric combination of the two directions' 6-vectors."""
    from .geometry import pose6_to_matrix
    pose6 = 0.5 * (out.pose6 - model.pose6(prev_enc, enc))
    return out._replace(pose6=pose6, pose=pose6_to_matrix(pose6))


def run_stream(model: CroCoDVO, frames_uint8: Sequence[np.ndarray], cfg: DVOConfig,
               bgr: bool = False, refine=None, symmetric: bool = False) -> List[DVOOutput]:
    """One DVOOutput (batch 1) per frame; frames are uint8 [H,W,3], resized if needed. With refine,
    each output's pose_confidence (a float attribute beside the tuple) is the refinement's."""
    outputs: List[DVOOutput] = []
    prev_enc = None
    prev_grey: Optional[np.ndarray] = None
    prev_T: Optional[np.ndarray] = None  # the previous frame's refined T_prev_cur
    param = next(model.parameters())
    with torch.no_grad():
        for frame in frames_uint8:
            # The float32 input, widened for a float64 model (the goldens' exact reference).
            img = images_to_tensor(frame, cfg, bgr=bgr).to(device=param.device, dtype=param.dtype)
            enc, hooks = model.encode(img)
            if prev_enc is None:
                out = first_frame_output(model, enc, hooks)
            else:
                out = model.forward_tokens(enc, hooks, prev_enc)
                if symmetric:
                    out = symmetric_pose(model, out, enc, prev_enc)
            if refine is not None:
                grey = _model_grey(frame, cfg, bgr)
                if prev_enc is not None:
                    out, prev_T = _refined(out, grey, prev_grey, refine, prev_T)
                prev_grey = grey
            outputs.append(out)
            prev_enc = enc
    return outputs


def _model_grey(frame: np.ndarray, cfg: DVOConfig, bgr: bool) -> np.ndarray:
    """The runtime's grey copy at the model's size: luma, then bilinear (align_corners=False) when
    the frame is another size (the runtime blends the taps' luma: equal up to rounding)."""
    from .pose_refine import grey_of
    grey = grey_of(frame, bgr)
    if grey.shape != (cfg.img_height, cfg.img_width):
        t = torch.from_numpy(grey)[None, None]
        grey = torch.nn.functional.interpolate(t, size=(cfg.img_height, cfg.img_width), mode="bilinear",
                                               align_corners=False)[0, 0].numpy()
    return grey


def _refined(out: DVOOutput, grey: np.ndarray, prev_grey: np.ndarray, K, prev_T):
    """(out with its pose refined from the head's (pose6 -> matrix in double, as the runtime),
    the refined T_prev_cur)."""
    from .geometry import matrix_to_axis_angle
    from .pose_refine import refine_pose, rodrigues
    p6 = out.pose6[0].double().numpy()
    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = rodrigues(p6[:3]), p6[3:]
    r = refine_pose(grey, prev_grey, out.depth[0, 0].numpy(), T0, K, T_velocity=prev_T)
    w = matrix_to_axis_angle(torch.from_numpy(r.T[None, :3, :3]))[0]
    pose6 = torch.cat([w, torch.from_numpy(r.T[:3, 3])]).float()[None]
    refined = out._replace(pose6=pose6, pose=torch.from_numpy(r.T).float()[None])
    return RefinedOutput(refined, r.confidence), r.T
