"""Intrinsics files (data/intrinsics.py): the accepted forms, the refusals with path, line and
expected form, the plausibility checks, the scaling from the resolution they are given at; and
frames of several sizes in one sequence (refused, or resized with --resize-frames)."""
import os

import numpy as np
import pytest
import torch

from crocodvo import pngio
from crocodvo.data import PairDataset, load_image_folder, load_sequences, load_tum_sequence, scale_intrinsics
from crocodvo.data.intrinsics import check_intrinsics, read_intrinsics_file
from crocodvo.errors import InputError, IntrinsicsError

FORM = "fx fy cx cy width height"


def _folder(tmp_path, sizes=((40, 30),) * 3, intr="30 31 19.5 14.5 40 30\n", name="seq"):
    d = tmp_path / name
    d.mkdir(parents=True)
    for i, (w, h) in enumerate(sizes):
        pngio.write_rgb8(str(d / f"{i:06d}.png"), np.random.default_rng(i).integers(0, 256, (h, w, 3), dtype=np.uint8))
    if intr is not None:
        (d / "intrinsics.txt").write_text(intr)
    return d


@pytest.mark.parametrize("text, want, wh", [
    ("30 31 19.5 14.5 40 30\n", (30, 31, 19.5, 14.5), (40, 30)),
    ("30, 31, 19.5, 14.5, 40, 30\n", (30, 31, 19.5, 14.5), (40, 30)),        # commas
    ("# fx fy cx cy\n30\t31 19.5 14.5  # at the frames' size\n", (30, 31, 19.5, 14.5), None),
    ("30 0 19.5\n0 31 14.5\n0 0 1\n", (30, 31, 19.5, 14.5), None),           # SC-Depth's cam.txt
    ("[[30, 0, 19.5],\n [0, 31, 14.5],\n [0, 0, 1]]\n", (30, 31, 19.5, 14.5), None),  # a printed numpy K
    ("30,0,19.5,0,31,14.5,0,0,1\n", (30, 31, 19.5, 14.5), None),              # K on one line
])
def test_accepted_forms(tmp_path, text, want, wh):
    p = tmp_path / "intrinsics.txt"
    p.write_text(text)
    assert read_intrinsics_file(str(p)) == (want, wh)


@pytest.mark.parametrize("text, line, what", [
    ('<?xml version="1.0"?>\n<opencv_storage>\n', 1, "XML calibration"),
    ("%YAML:1.0\ncamera_matrix: !!opencv-matrix\n", 1, "YAML calibration"),
    ("\n30 31 19.5 14.5 40\n", 2, "5 numbers"),
    ("30 31 19,5 14,5 40 30\n", 1, "8 numbers"),                         # decimal commas
    ("30 0 19.5 0\n0 31 14.5 0\n0 0 1 0\n", 1, "3x4 projection matrix"),
    ("30 1 19.5\n0 31 14.5\n0 0 1\n", 1, "skew"),
    ("30 0 19.5\n0 31 14.5\n0 0 2\n", 1, "not a camera matrix"),
    ("30 31 19.5 14.5 40.5 30\n", 1, "whole pixel counts"),
    ("fx=30 fy=31\n", 1, "'fx=30' is not a number"),
    ("# nothing\n", None, "empty"),
])
def test_refused_forms_name_path_line_and_form(tmp_path, text, line, what):
    p = tmp_path / "intrinsics.txt"
    p.write_text(text)
    with pytest.raises(IntrinsicsError) as e:
        read_intrinsics_file(str(p))
    msg = str(e.value)
    assert msg.startswith(str(p) + ": ") and what in msg and FORM in msg, msg
    if line is not None:
        assert f"line {line}" in msg or f"lines {line}-" in msg, msg


@pytest.mark.parametrize("values, what", [
    ((0.86, 0.86, 0.5, 0.5), "normalised intrinsics"),
    ((5.0, 5.0, 20.0, 15.0), "fx = 5 is below 10 pixels"),
    ((30.0, 4001.0, 20.0, 15.0), "fy = 4001 pixels is above 100x the width"),
    ((30.0, 30.0, 319.5, 239.5), "principal point (319.5, 239.5) lies outside the 40x30 image"),
    ((30.0, float("nan"), 20.0, 15.0), "not finite"),
])
def test_implausible_values_are_refused(tmp_path, values, what):
    with pytest.raises(IntrinsicsError, match="^--intrinsics: .*" + what.replace("(", r"\(").replace(")", r"\)")):
        check_intrinsics(values, 40, 30, "--intrinsics")
    d = _folder(tmp_path, intr=" ".join(str(v) for v in values) + "\n")
    with pytest.raises(IntrinsicsError) as e:
        load_image_folder(str(d))
    assert str(e.value).startswith(f"{d / 'intrinsics.txt'}: line 1: ")
    with pytest.raises(IntrinsicsError, match="^--intrinsics: "):
        load_sequences("folder", str(d), intrinsics=list(values))
    assert check_intrinsics((30, 31, 19.5, 14.5), 40, 30, "x") == (30.0, 31.0, 19.5, 14.5)


def test_intrinsics_at_another_resolution_are_scaled(tmp_path):
    # given at 80x60, frames 40x30: scaled with the pixel-centre convention
    d = _folder(tmp_path, intr="60 62 39.5 29.5 80 60\n")
    seq = load_image_folder(str(d))
    assert (seq.width, seq.height) == (40, 30)
    assert seq.intrinsics == pytest.approx((30.0, 31.0, 19.5, 14.5))
    # the same in the TUM layout
    (d / "rgb.txt").write_text("".join(f"{i}.0 {i:06d}.png\n" for i in range(3)))
    assert load_tum_sequence(str(d)).intrinsics == pytest.approx((30.0, 31.0, 19.5, 14.5))
    # another aspect ratio cannot be scaled (a crop?)
    (d / "intrinsics.txt").write_text("60 62 39.5 19.5 80 40\n")
    with pytest.raises(IntrinsicsError, match="for 80x40 but the frames .* are 40x30, another aspect ratio"):
        load_image_folder(str(d))


def test_mixed_frame_sizes_refused_or_resized_with_their_own_intrinsics(tmp_path):
    sizes = [(40, 30), (80, 60), (40, 30), (20, 15)]
    d = _folder(tmp_path, sizes=sizes, intr="60 62 39.5 29.5 80 60\n")
    with pytest.raises(InputError) as e:
        load_image_folder(str(d))
    msg = str(e.value)
    assert f"{d / '000000.png'} is 40x30, {d / '000001.png'} is 80x60" in msg and "--resize-frames" in msg, msg
    seq = load_image_folder(str(d), resize_frames=True)
    assert seq.frame_sizes == sizes and (seq.width, seq.height) == (80, 60)
    for i, wh in enumerate(sizes):  # each frame's intrinsics at its own size
        assert seq.frame_intrinsics(i) == pytest.approx(scale_intrinsics((60, 62, 39.5, 29.5), (80, 60), wh))
    ds = PairDataset([seq], 64, 48, strides=(1,))
    want = scale_intrinsics((60, 62, 39.5, 29.5), (80, 60), (64, 48))
    for k in range(len(ds)):
        it = ds[k]
        assert it["cur"].shape == (3, 48, 64)
        K = it["K"]
        assert torch.allclose(K, torch.tensor([[want[0], 0, want[2]], [0, want[1], want[3]], [0, 0, 1]],
                                              dtype=torch.float32), atol=1e-5)
    # without the resolution of the intrinsics there is nothing to scale from
    (d / "intrinsics.txt").write_text("30 31 19.5 14.5\n")
    with pytest.raises(IntrinsicsError, match="2 sizes|3 sizes"):
        load_image_folder(str(d), resize_frames=True)
    # frames of one size: unchanged behaviour, no per-frame sizes
    one = load_image_folder(str(_folder(tmp_path / "b")))
    assert one.frame_sizes is None and one.intrinsics == (30.0, 31.0, 19.5, 14.5)
