"""Photometric pose refinement (crocodvo.pose_refine, the runtime's pose_refine option).

* The reference, with the generator's depth (data/sample_stream's ground truth) and no motion as
  the start, finds every consecutive motion: rotation and translation errors far below the
  motion itself.
* The runtime (libdvo.so through dvo_ctypes, the CPU's kernel family and the reference one)
  matches the reference on the bundled trained model over the 24 sample frames: the refined pose's
  rotation and translation within the foundation's parity budget (relative L2 <= 1e-4), the depth
  unchanged by the option.
* On the sample stream the refined trajectory is far closer to the ground truth than the pose
  head's and than no motion (ATE after Sim(3) alignment), and the per-pair rotation error lower.
"""
import os

import numpy as np
import pytest

import dvo_ctypes
from test_quantize import TRAINED_CHECKPOINT, TRAINED_DVO, sample_frames

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
SAMPLE = os.path.join(ROOT, "data", "sample_stream")
PARITY = 1e-4


def sample_sequence():
    from crocodvo.data import load_sequences
    from crocodvo.eval_metrics import load_eval_sequence
    seq = load_sequences("synthetic", os.path.dirname(SAMPLE), names=[os.path.basename(SAMPLE)])[0]
    frames, depths, poses = load_eval_sequence(seq)
    return seq, frames, depths, poses


def rotation_error_deg(A, B):
    c = 0.5 * (np.trace(A[:3, :3].T @ B[:3, :3]) - 1.0)
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rel_l2(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12))


def test_reference_finds_the_motion_with_the_true_depth():
    from crocodvo import pose_refine as pr
    from crocodvo.data.common import relative_pose
    seq, frames, depths, poses = sample_sequence()
    K = pr.Intrinsics(*seq.intrinsics)
    assert (seq.width, seq.height) == (160, 128) and depths[0].shape == (128, 160)
    rot_err, rot_motion, t_err = [], [], []
    for i in range(1, len(frames)):
        truth = relative_pose(poses[i - 1], poses[i])
        r = pr.refine_pose(pr.grey_of(frames[i]), pr.grey_of(frames[i - 1]), depths[i], np.eye(4), K)
        T = r.T
        # the true depth explains nearly every pixel once the motion is found
        assert r.confidence > 0.8, (i, r.confidence)
        rot_err.append(rotation_error_deg(T, truth))
        rot_motion.append(rotation_error_deg(np.eye(4), truth))
        t_err.append(np.linalg.norm(T[:3, 3] - truth[:3, 3]) / np.linalg.norm(truth[:3, 3]))
    # From no motion (rotation error = the motion, about 0.5 deg a step; translation error 100 %)
    # to a rotation error of a fifth of a pixel or less at f = 114 px (0.1 deg) on average:
    assert np.mean(rot_motion) > 0.3
    assert np.mean(rot_err) < 0.1 and max(rot_err) < 0.2, rot_err
    assert np.mean(t_err) < 0.3 and max(t_err) < 0.5, t_err


def test_reference_keeps_the_identity_on_the_first_frame_and_the_depth():
    import torch
    from crocodvo import model_from_training_checkpoint
    from crocodvo.pose_refine import Intrinsics
    from crocodvo.stream import run_stream
    from conftest import require_file
    require_file(TRAINED_CHECKPOINT, "the trained checkpoint")
    torch.set_num_threads(2)
    model = model_from_training_checkpoint(TRAINED_CHECKPOINT)
    frames = sample_frames()[:4]
    plain = run_stream(model, frames, model.cfg)
    refined = run_stream(model, frames, model.cfg, refine=Intrinsics(114.251841, 114.251841, 79.5, 63.5))
    assert torch.equal(refined[0].pose, plain[0].pose) and torch.equal(refined[0].pose6, plain[0].pose6)
    for a, b in zip(plain, refined):
        assert torch.equal(a.depth, b.depth)
    assert all(not torch.allclose(a.pose6, b.pose6) for a, b in zip(plain[1:], refined[1:]))


_REFERENCE = {}


def reference_outputs():
    if not _REFERENCE:
        import torch
        from conftest import require_file
        from crocodvo import model_from_training_checkpoint
        from crocodvo.pose_refine import Intrinsics
        from crocodvo.stream import run_stream
        require_file(TRAINED_CHECKPOINT, "the trained checkpoint")
        torch.set_num_threads(2)
        model = model_from_training_checkpoint(TRAINED_CHECKPOINT)
        seq = sample_sequence()[0]
        K = Intrinsics(*seq.intrinsics)
        frames = sample_frames()
        # the runtime's defaults: pose_symmetric on
        _REFERENCE.update(K=K, frames=frames, refined=run_stream(model, frames, model.cfg, refine=K, symmetric=True))
    return _REFERENCE


def runtime_poses(family, refine=True):
    from conftest import require_file
    require_file(dvo_ctypes.LIBRARY, "libdvo.so")
    require_file(TRAINED_DVO, "the trained .dvo")
    ref = reference_outputs()
    K = ref["K"]
    lib = dvo_ctypes.load()
    with dvo_ctypes.Model(lib, TRAINED_DVO, None if family == "auto" else family) as m, \
            dvo_ctypes.Session(m, 2, (K.fx, K.fy, K.cx, K.cy) if refine else None) as s:
        return [s.push(f) for f in ref["frames"]]


@pytest.mark.parametrize("family", ["auto", "reference"])
def test_runtime_matches_the_reference(family):
    ref = reference_outputs()
    got = runtime_poses(family)
    plain = runtime_poses(family, refine=False)
    for i, (r, g, p) in enumerate(zip(ref["refined"], got, plain)):
        assert np.array_equal(g.depth, p.depth), f"frame {i}: pose_refine changed the depth"
        assert p.pose_confidence == -1.0, f"frame {i}: a confidence without refinement"
        if i == 0:
            assert np.array_equal(g.pose, np.eye(4)) and not g.pose6.any()
            assert g.pose_confidence == -1.0, "a confidence on the stream's first frame"
            continue
        r6 = r.pose6[0].double().numpy()
        assert rel_l2(g.pose6[:3], r6[:3]) <= PARITY, f"frame {i}: rotation {g.pose6[:3]} vs {r6[:3]}"
        assert rel_l2(g.pose6[3:], r6[3:]) <= PARITY, f"frame {i}: translation {g.pose6[3:]} vs {r6[3:]}"
        assert rel_l2(g.pose, r.pose[0].double().numpy()) <= PARITY
        # the inlier share: a pixel or two may fall either side of the Huber threshold
        assert 0.0 < g.pose_confidence <= 1.0 and abs(g.pose_confidence - r.pose_confidence) <= 1e-3, \
            (i, g.pose_confidence, r.pose_confidence)
        # and the refinement did move it away from the head's pose
        assert rel_l2(p.pose6[3:], r6[3:]) > 100 * PARITY, f"frame {i}: the refinement did not move the pose"


def test_refined_trajectory_is_far_closer_to_the_truth():
    from crocodvo.data.common import relative_pose
    from crocodvo.eval_metrics import ate, chain_relative_poses
    _, _, _, gt = sample_sequence()
    refined = runtime_poses("auto")
    head = runtime_poses("auto", refine=False)
    n = len(gt)
    assert len(refined) == n
    ate_of = {}
    for name, outs in (("refined", refined), ("head", head)):
        traj = chain_relative_poses([o.pose for o in outs[1:]])
        ate_of[name] = ate(traj[:, :3, 3], gt[:, :3, 3])["ate_rmse"]
    zero = ate(np.zeros((n, 3)), gt[:, :3, 3])["ate_rmse"]
    assert ate_of["refined"] < 0.25 * ate_of["head"], ate_of
    assert ate_of["refined"] < 0.1 * zero, (ate_of, zero)
    rot = {name: np.mean([rotation_error_deg(o.pose, relative_pose(gt[i], gt[i + 1])) for i, o in enumerate(outs[1:])])
           for name, outs in (("refined", refined), ("head", head))}
    assert rot["refined"] < 0.5 * rot["head"], rot


def test_trainer_refinement_keeps_the_length_and_finds_the_rotation():
    """refine_prior_poses (the trainer's online E-step) on sample-stream pairs with the true depth:
    a prior 0.6 deg and 25 deg of direction off, 1.3x too long, comes back at its own length with
    the rotation and the direction found."""
    import torch
    from crocodvo.data.common import relative_pose
    from crocodvo.pose_refine import refine_prior_poses, rodrigues
    seq, frames, depths, poses = sample_sequence()
    idx = [3, 9, 15, 21]
    cur = torch.stack([torch.from_numpy(frames[i]).permute(2, 0, 1).float() / 255 for i in idx])
    prev = torch.stack([torch.from_numpy(frames[i - 1]).permute(2, 0, 1).float() / 255 for i in idx])
    depth = torch.stack([torch.from_numpy(depths[i])[None] for i in idx])
    fx, fy, cx, cy = seq.intrinsics
    K = torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]).expand(len(idx), 3, 3)
    truth = np.stack([relative_pose(poses[i - 1], poses[i]) for i in idx])
    prior = truth.copy()
    for T in prior:
        T[:3, :3] = rodrigues(np.radians([0.0, 0.6, 0.0])) @ T[:3, :3]
        T[:3, 3] = 1.3 * (rodrigues(np.radians([25.0, 0.0, 0.0])) @ T[:3, 3])
    out = refine_prior_poses(cur, prev, depth, K, torch.from_numpy(prior).float()).double().numpy()
    for T, P, G in zip(out, prior, truth):
        assert np.isclose(np.linalg.norm(T[:3, 3]), np.linalg.norm(P[:3, 3]), rtol=1e-6)
        assert rotation_error_deg(P, G) > 0.5
        assert rotation_error_deg(T, G) < 0.15
        cos = T[:3, 3] @ G[:3, 3] / np.linalg.norm(T[:3, 3]) / np.linalg.norm(G[:3, 3])
        assert np.degrees(np.arccos(min(1.0, cos))) < 10.0
