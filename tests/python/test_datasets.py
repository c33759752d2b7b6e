"""Dataset loaders (crocodvo.data) on tiny fixtures built here in each format."""
import os

import numpy as np
import pytest
import torch

from crocodvo import pngio
from crocodvo.data import (PairDataset, associate, load_image_folder, load_kitti, load_nyu_raw,
                           load_sequences, load_tum_sequence, read_rgb, resize_depth, resize_rgb,
                           scale_intrinsics, write_pnm)
from crocodvo.data.kitti import kitti_intrinsics, parse_split_line
from crocodvo.data.nyu import depth_from_raw
from crocodvo.data.tum import BONN_INTRINSICS, TUM_INTRINSICS


def _img(h, w, k):
    rng = np.random.default_rng(k)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def _quat_z(a):  # rotation about z by a, as (qx, qy, qz, qw)
    return (0.0, 0.0, np.sin(a / 2), np.cos(a / 2))


def make_tum(root, name="rgbd_dataset_freiburg3_walking", n=5, w=40, h=30, intr_file=False):
    d = os.path.join(root, name)
    os.makedirs(os.path.join(d, "rgb"))
    os.makedirs(os.path.join(d, "depth"))
    rgb_lines, depth_lines, gt_lines = ["# color images"], ["# depth maps"], ["# timestamp tx ty tz qx qy qz qw"]
    for i in range(n):
        t = 100.0 + i / 30.0
        pngio.write_rgb8(os.path.join(d, "rgb", f"{t:.6f}.png"), _img(h, w, i))
        td = t + 0.004  # depth slightly later, as on the real sensor
        pngio.write_gray16(os.path.join(d, "depth", f"{td:.6f}.png"), np.full((h, w), 5000 * (1 + i), np.uint16))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{td:.6f} depth/{td:.6f}.png")
    for k in range(n * 3 + 2):  # 100 Hz ground truth, x moves 1 cm per 10 ms
        t = 100.0 + k / 100.0 - 0.005
        q = _quat_z(0.01 * k)
        gt_lines.append(f"{t:.4f} {0.01 * k:.4f} 0 0 {q[0]} {q[1]} {q[2]} {q[3]}")
    for fname, lines in (("rgb.txt", rgb_lines), ("depth.txt", depth_lines), ("groundtruth.txt", gt_lines)):
        with open(os.path.join(d, fname), "w") as f:
            f.write("\n".join(lines) + "\n")
    if intr_file:
        with open(os.path.join(d, "intrinsics.txt"), "w") as f:
            f.write(f"30 31 19.5 14.5 {w} {h}\n")
    return d


def test_associate_nearest_within_max_dt():
    idx = associate(np.array([0.0, 1.0, 2.0, 5.0]), np.array([0.01, 0.995, 2.5, 4.99]), 0.02)
    assert idx.tolist() == [0, 1, -1, 3]


def test_tum_sequence_association_and_intrinsics(tmp_path):
    d = make_tum(str(tmp_path))
    seq = load_tum_sequence(d)
    assert len(seq) == 5 and (seq.width, seq.height) == (40, 30)
    assert seq.intrinsics == TUM_INTRINSICS["freiburg3"]   # picked by the folder name
    assert seq.depth_files[2].endswith(f"{100 + 2 / 30 + 0.004:.6f}.png")
    assert seq.read_depth(2).mean() == pytest.approx(3.0)
    # frame 3 at t = 100.1: nearest ground truth line k = 10 or 11 (t = 100.095 / 100.105)
    assert seq.poses[3, 0, 3] in (pytest.approx(0.10), pytest.approx(0.11))
    assert np.allclose(seq.poses[0][:3, :3] @ seq.poses[0][:3, :3].T, np.eye(3))
    # intrinsics.txt wins over the name
    d2 = make_tum(str(tmp_path / "b"), name="seq", intr_file=True)
    assert load_tum_sequence(d2).intrinsics == (30.0, 31.0, 19.5, 14.5)


def test_bonn_defaults_and_dispatch(tmp_path):
    make_tum(str(tmp_path), name="rgbd_bonn_balloon")
    seqs = load_sequences("bonn", str(tmp_path))
    assert len(seqs) == 1 and seqs[0].intrinsics == BONN_INTRINSICS


def test_pairs_strides_resize_and_gt_pose(tmp_path):
    d = make_tum(str(tmp_path), intr_file=True)
    seq = load_tum_sequence(d)
    ds = PairDataset([seq], 80, 60, strides=(1, 2), with_depth=True)
    # per cur frame, every stride: (prev, cur)
    assert [p[1:] for p in ds.pairs] == [(0, 1), (1, 2), (0, 2), (2, 3), (1, 3), (3, 4), (2, 4)]
    it = ds[1]
    assert it["cur"].shape == (3, 60, 80) and it["cur"].dtype == torch.float32
    assert 0.0 <= it["cur"].min() and it["cur"].max() <= 1.0
    # intrinsics scaled by 2 with the pixel-centre convention
    assert torch.allclose(it["K"], torch.tensor([[60.0, 0, 39.5], [0, 62.0, 29.5], [0, 0, 1]]))
    assert it["depth_cur"].shape == (1, 60, 80) and it["depth_cur"].mean().item() == pytest.approx(3.0)
    T = it["pose_prev_cur"].numpy()
    _, i, j = ds.pairs[1]
    assert (i, j) == (1, 2)
    want = np.linalg.inv(seq.poses[i]) @ seq.poses[j]
    assert np.allclose(T, want, atol=1e-6)


def test_scaled_intrinsics_are_consistent_with_bilinear_resize():
    # A 3D point projects to (u, v) at 64x48; after resizing to 40x30 the bilinear resize of a
    # delta-like blob centred at (u, v) peaks at the scaled intrinsics' projection.
    fx, fy, cx, cy = 50.0, 50.0, 31.5, 23.5
    X = np.array([0.3, -0.2, 2.0])
    u, v = fx * X[0] / X[2] + cx, fy * X[1] / X[2] + cy
    yy, xx = np.mgrid[0:48, 0:64]
    blob = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 4.0 ** 2))
    img = np.repeat((blob * 255).astype(np.uint8)[:, :, None], 3, axis=2)
    small = resize_rgb(img, 40, 30)[0].numpy()
    fx2, fy2, cx2, cy2 = scale_intrinsics((fx, fy, cx, cy), (64, 48), (40, 30))
    u2, v2 = fx2 * X[0] / X[2] + cx2, fy2 * X[1] / X[2] + cy2
    w = small / small.sum()
    yy2, xx2 = np.mgrid[0:30, 0:40]
    assert abs((w * xx2).sum() - u2) < 0.1 and abs((w * yy2).sum() - v2) < 0.1


def test_resize_depth_is_nearest_at_centres():
    d = np.arange(16, dtype=np.float32).reshape(4, 4)
    # 4 -> 2: destination centres map to source 0.5 and 2.5; ties go up
    assert resize_depth(d, 2, 2)[0].tolist() == [[5.0, 7.0], [13.0, 15.0]]
    assert resize_depth(d, 4, 4)[0].tolist() == d.tolist()
    r = resize_depth(d, 8, 8)[0]
    assert r[0, 0] == 0 and r[7, 7] == 15 and r[3, 3] == d[1, 1]


def make_kitti(root, w=62, h=19, n=4):
    date = "2011_09_26"
    os.makedirs(os.path.join(root, date))
    with open(os.path.join(root, date, "calib_cam_to_cam.txt"), "w") as f:
        f.write("calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n")
        f.write(f"S_rect_02: {w:.6e} {h:.6e}\n")
        f.write("P_rect_02: 7.215377e+01 0.000000e+00 3.095593e+01 4.485728e+00 0.000000e+00 "
                "7.215377e+01 9.2854e+00 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n")
        f.write("P_rect_03: 7.0e+01 0 3.0e+01 -3.3e+01 0 7.0e+01 9.0e+00 0 0 0 1 0\n")
    for drive in ("2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync"):
        for cam in ("image_02", "image_03"):
            dd = os.path.join(root, date, drive, cam, "data")
            os.makedirs(dd)
            for i in range(n):
                pngio.write_rgb8(os.path.join(dd, f"{i:010d}.png"), _img(h, w, i))
    return date


def test_kitti_calibration_split_and_pairs(tmp_path):
    make_kitti(str(tmp_path))
    intr, wh = kitti_intrinsics(str(tmp_path / "2011_09_26" / "calib_cam_to_cam.txt"))
    assert intr == pytest.approx((72.15377, 72.15377, 30.95593, 9.2854)) and wh == (62, 19)
    assert parse_split_line("2011_09_26/2011_09_26_drive_0002_sync 0000000002 r") == \
        ("2011_09_26/2011_09_26_drive_0002_sync", "image_03", 2)
    assert parse_split_line("2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000003.png") == \
        ("2011_09_26/2011_09_26_drive_0001_sync", "image_02", 3)
    split = tmp_path / "train_files.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0001_sync 2 l\n2011_09_26/2011_09_26_drive_0001_sync 3 l\n"
                     "2011_09_26/2011_09_26_drive_0002_sync 0000000001 r\n")
    seqs = load_kitti(str(tmp_path), str(split))
    assert [s.name for s in seqs] == ["2011_09_26/2011_09_26_drive_0001_sync/image_02",
                                      "2011_09_26/2011_09_26_drive_0002_sync/image_03"]
    assert seqs[1].intrinsics == (70.0, 70.0, 30.0, 9.0)
    ds = PairDataset(seqs, 64, 32, strides=(1, 2))
    assert [p for p in ds.pairs] == [(0, 1, 2), (0, 0, 2), (0, 2, 3), (0, 1, 3), (1, 0, 1)]
    assert ds[0]["cur"].shape == (3, 32, 64)
    assert len(load_kitti(str(tmp_path))) == 2  # every drive, image_02


def make_nyu(root, n=4, w=32, h=24):
    d = os.path.join(root, "kitchen_0001")
    os.makedirs(d)
    for i in range(n):
        ts = 1294439283.0 + 0.04 * i
        write_pnm(os.path.join(d, f"r-{ts:.6f}-{1000 + i}.ppm"), _img(h, w, i))
        write_pnm(os.path.join(d, f"d-{ts + 0.01:.6f}-{2000 + i}.pgm"), np.full((h, w), 900 + i, np.uint16))
        open(os.path.join(d, f"a-{ts:.6f}-{3000 + i}.dump"), "wb").close()
    return d


def test_nyu_raw_folder(tmp_path):
    d = make_nyu(str(tmp_path))
    seqs = load_nyu_raw(str(tmp_path))
    assert len(seqs) == 1 and len(seqs[0]) == 4 and (seqs[0].width, seqs[0].height) == (32, 24)
    assert seqs[0].rgb_files[0].endswith("-1000.ppm")
    assert np.array_equal(read_rgb(seqs[0].rgb_files[1]), _img(24, 32, 1))
    dep = seqs[0].read_depth(1)
    assert dep.shape == (24, 32) and dep[0, 0] == pytest.approx(351.3 / (1092.5 - 901), rel=1e-5)
    assert depth_from_raw(np.array([2047]))[0] == 0.0
    assert len(PairDataset(seqs, 32, 24, strides=(1,))) == 3


def test_image_folder_with_intrinsics_or_cam_txt(tmp_path):
    d = tmp_path / "stream"
    d.mkdir()
    for i in range(3):
        pngio.write_rgb8(str(d / f"{i:06d}.png"), _img(20, 30, i))
    with pytest.raises(ValueError, match="intrinsics"):
        load_image_folder(str(d))
    (d / "cam.txt").write_text("25 0 14.5\n0 26 9.5\n0 0 1\n")
    seq = load_image_folder(str(d))
    assert seq.intrinsics == (25.0, 26.0, 14.5, 9.5) and len(seq) == 3
    assert load_sequences("folder", str(tmp_path))[0].rgb_files == seq.rgb_files
    with pytest.raises(ValueError, match="x.jpg: no such file"):
        read_rgb(str(d / "x.jpg"))
