"""dvo_eval's metrics against an independent NumPy implementation (eval_reference.py).

dvo_eval runs the bundled model over sequences in each layout it reads (TUM, a KITTI Eigen-style
split with depth-benchmark ground truth at twice the model's resolution, NYUv2, a plain folder
with a KITTI-format pose file), writes its metrics (--json) and its per-frame predictions (--dump);
the reference recomputes every metric from the dump and the ground-truth files and must agree to
1e-6 relative. The binaries come from $DVO_BUILD_DIR (default build/); the test fails when
dvo_eval has not been built (scripts/test.sh builds it).
"""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
import eval_reference as ref  # noqa: E402
from crocodvo import pngio, synthetic  # noqa: E402

BUILD = os.environ.get("DVO_BUILD_DIR", os.path.join(ROOT, "build"))
DVO_EVAL = os.path.join(BUILD, "tools", "dvo_eval")
MODEL = os.path.join(ROOT, "models", "zoo", "crocodvo-small-dpt-ad.dvo")
SAMPLE = os.path.join(ROOT, "data", "sample_stream")
REL = 1e-6

@pytest.fixture(autouse=True)
def _dvo_eval_built():
    from conftest import require_file
    require_file(DVO_EVAL, "dvo_eval")


def run_eval(tmp_path, name, *args):
    out = tmp_path / name
    out.mkdir()
    cmd = [DVO_EVAL, "--model", MODEL, "--threads", "2", "--quiet", "--json", str(out / "metrics.json"),
           "--dump", str(out / "dump"), *map(str, args)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr + res.stdout
    with open(out / "metrics.json") as f:
        metrics = json.load(f)
    return metrics, ref.evaluate_dump(str(out / "dump")), res.stdout


def close(a, b, what):
    assert np.isfinite(a) and np.isfinite(b), what
    assert abs(a - b) <= REL * max(abs(a), abs(b), 1e-12), f"{what}: dvo_eval {a!r} vs reference {b!r}"


def compare(metrics, reference, odometry=True):
    assert metrics["depth"]["images"] == reference["depth"]["images"] > 0
    for k in ref.DEPTH_KEYS + ("median_scale_mean",):
        close(metrics["depth"][k], reference["depth"][k], "depth " + k)
    # per frame too
    per = {f["index"]: f for f in metrics["per_frame"] if "abs_rel" in f}
    assert sorted(per) == sorted(reference["per_frame"])
    for i, r in reference["per_frame"].items():
        for k in ref.DEPTH_KEYS + ("scale",):
            close(per[i][k], r[k], f"frame {i} {k}")
        assert per[i]["valid_pixels"] == r["valid_pixels"]
    if odometry:
        assert metrics["odometry"] is not None and reference["odometry"] is not None
        for k, v in reference["odometry"].items():
            close(metrics["odometry"][k], v, "odometry " + k)
    else:
        assert metrics["odometry"] is None


def test_tum_layout(tmp_path):
    metrics, reference, stdout = run_eval(tmp_path, "tum", "--input", SAMPLE)
    compare(metrics, reference)
    assert metrics["depth"]["images"] == 24 and metrics["odometry"]["poses"] == 24
    assert metrics["depth"]["max_depth"] == 10 and metrics["depth"]["crop"] == "none"
    assert "| AbsRel |" in stdout and "ATE RMSE" in stdout


@pytest.mark.parametrize("crop,lo,hi,extra", [
    ("garg", 0.5, 3.0, []),
    ("eigen", 1e-3, 80.0, ["--no-median-scaling"]),
    ("nyu", 1.0, 2.5, []),
])
def test_crops_and_caps(tmp_path, crop, lo, hi, extra):
    metrics, reference, _ = run_eval(tmp_path, crop, "--input", SAMPLE, "--max-frames", 10, "--crop", crop,
                                     "--min-depth", lo, "--max-depth", hi, *extra)
    assert metrics["depth"]["crop"] == crop and metrics["depth"]["min_depth"] == lo
    compare(metrics, reference)


def test_timestamp_association_skips_unmatched_poses(tmp_path):
    # Ground truth with every third pose missing and the rest shifted by 5 ms: association by time.
    seq = tmp_path / "seq"
    shutil.copytree(SAMPLE, seq)
    lines = [l for l in open(seq / "groundtruth.txt") if not l.startswith("#")]
    with open(seq / "groundtruth.txt", "w") as f:
        for k, l in enumerate(lines):
            if k % 3 == 1:
                continue
            v = l.split()
            f.write(" ".join([f"{float(v[0]) + 0.005:.6f}"] + v[1:]) + "\n")
    metrics, reference, _ = run_eval(tmp_path, "assoc", "--input", seq)
    assert metrics["odometry"]["poses"] == 16
    compare(metrics, reference)


def _upsample(a, k=2):
    return np.repeat(np.repeat(a, k, axis=0), k, axis=1)


def test_kitti_layout(tmp_path):
    # A KITTI raw tree from the sample stream at twice its size: images in
    # DATE/DRIVE/image_02/data/%010d.png, depth-benchmark ground truth (uint16, m * 256) in
    # GT/train/DRIVE/proj_depth/groundtruth/image_02/, a Monodepth2-style split file.
    s = synthetic.load_sequence(SAMPLE)
    raw, gt = tmp_path / "raw", tmp_path / "gt"
    drive = "2011_09_26_drive_0001_sync"
    img_dir = raw / "2011_09_26" / drive / "image_02" / "data"
    gt_dir = gt / "train" / drive / "proj_depth" / "groundtruth" / "image_02"
    img_dir.mkdir(parents=True)
    gt_dir.mkdir(parents=True)
    for i in range(12):
        pngio.write_rgb8(str(img_dir / f"{i:010d}.png"), _upsample(s["rgb"][i]))
        d = np.round(_upsample(s["depth"][i]) * 256.0).astype(np.uint16)
        d[::7, ::5] = 0  # sparse-ish ground truth: invalid pixels
        pngio.write_gray16(str(gt_dir / f"{i:010d}.png"), d)
    split = tmp_path / "test_files.txt"
    split.write_text("".join(f"2011_09_26/{drive} {i:010d} l\n" for i in (0, 3, 6, 9, 11)))
    metrics, reference, _ = run_eval(tmp_path, "kitti", "--dataset", "kitti", "--input", raw, "--split", split,
                                     "--gt-depth", gt)
    assert metrics["mode"] == "pairs" and metrics["depth"]["crop"] == "garg"
    assert metrics["depth"]["max_depth"] == 80 and metrics["depth"]["images"] == 5
    compare(metrics, reference, odometry=False)
    # the dump holds the prediction at the ground truth's resolution
    assert np.load(tmp_path / "kitti" / "dump" / "pred_000000.npy").shape == (256, 320)


def test_nyu_layout(tmp_path):
    s = synthetic.load_sequence(SAMPLE)
    d = tmp_path / "nyu"
    (d / "rgb").mkdir(parents=True)
    (d / "depth").mkdir()
    for i in range(0, 24, 4):
        pngio.write_rgb8(str(d / "rgb" / f"{i:05d}.png"), s["rgb"][i])
        pngio.write_gray16(str(d / "depth" / f"{i:05d}.png"), np.round(s["depth"][i] * 1000).astype(np.uint16))
    metrics, reference, _ = run_eval(tmp_path, "nyu_out", "--dataset", "nyu", "--input", d)
    assert metrics["mode"] == "single" and metrics["depth"]["crop"] == "nyu" and metrics["depth"]["images"] == 6
    compare(metrics, reference, odometry=False)


def test_folder_with_kitti_format_poses(tmp_path):
    s = synthetic.load_sequence(SAMPLE)
    d = tmp_path / "folder"
    (d / "depth").mkdir(parents=True)
    with open(d / "poses.txt", "w") as f:
        for i in range(24):
            shutil.copy(s["rgb_files"][i], d / f"frame_{i:04d}.png")
            pngio.write_gray16(str(d / "depth" / f"frame_{i:04d}.png"),
                               np.round(s["depth"][i] * 1000).astype(np.uint16))
            f.write(" ".join(f"{v:.12g}" for v in s["poses"][i][:3].reshape(-1)) + "\n")
    metrics, reference, _ = run_eval(tmp_path, "folder_out", "--dataset", "folder", "--input", d,
                                     "--groundtruth", d / "poses.txt")
    compare(metrics, reference)
    with open(tmp_path / "folder_out" / "dump" / "meta.json") as f:
        meta = json.load(f)
    assert meta["association"] == "index" and meta["groundtruth_format"] == "kitti"


def test_reference_itself_on_known_values():
    # The reference's own sanity: a perfect prediction up to scale, an exact trajectory up to Sim(3).
    gt = np.linspace(0.5, 5.0, 200, dtype=np.float32).reshape(10, 20)
    m = ref.depth_metrics(gt * 3.0, gt, 1e-3, 10.0, "none")
    assert m["abs_rel"] < 1e-7 and m["a1"] == 1.0 and abs(m["scale"] - 1 / 3) < 1e-7
    rng = np.random.default_rng(0)
    gts = []
    for i in range(20):
        T = np.eye(4)
        T[:3, 3] = rng.normal(size=3)
        gts.append(T)
    est = [g.copy() for g in gts]
    for e in est:
        e[:3, 3] *= 0.1  # the scale a monocular estimate may have
    o = ref.odometry_metrics(est, gts)
    assert o["ate_rmse"] < 1e-9 and abs(o["scale"] - 10) < 1e-9 and o["rpe_trans_rmse"] < 1e-9
    assert o["ground_trans_mean"] < 1e-9 and o["ground_rot_mean_deg"] < 1e-9


def test_bad_arguments_fail_cleanly(tmp_path):
    for args, needle in [
        (["--input", str(tmp_path / "missing")], "no such folder"),
        (["--input", SAMPLE, "--crop", "square"], "--crop"),
        (["--input", SAMPLE, "--dataset", "kitti"], "--split"),
        (["--input", SAMPLE, "--min-depth", "5", "--max-depth", "1"], "min-depth"),
    ]:
        res = subprocess.run([DVO_EVAL, "--model", MODEL, *args], capture_output=True, text=True, timeout=60)
        assert res.returncode != 0
        assert needle in res.stderr, res.stderr
    # the self-check without intrinsics is refused with a message
    seq = tmp_path / "nointr"
    shutil.copytree(SAMPLE, seq)
    os.remove(seq / "intrinsics.txt")
    res = subprocess.run([DVO_EVAL, "--model", MODEL, "--input", str(seq), "--self-check"], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode != 0 and "intrinsics" in res.stderr
