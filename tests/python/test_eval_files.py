"""dvo_eval on another system's outputs (docs/EVALUATION.md, "Scoring files"): --estimate TRAJ.txt
and --depth-dir DIR score a trajectory and depth maps against the sequence's ground truth with the
metrics a model run gets.

The other system here is dvo_run itself (its trajectory and depth PNGs), so the files must score
as dvo_eval's own model run does, and the ground truth given back as the estimate must score as a
perfect one.
"""
import json
import os
import subprocess

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
BUILD = os.environ.get("DVO_BUILD_DIR", os.path.join(ROOT, "build"))
DVO_RUN = os.path.join(BUILD, "tools", "dvo_run")
DVO_EVAL = os.path.join(BUILD, "tools", "dvo_eval")
MODEL = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.dvo")
SAMPLE = os.path.join(ROOT, "data", "sample_stream")


def evaluate(tmp_path, name, *args):
    out = tmp_path / f"{name}.json"
    r = subprocess.run([DVO_EVAL, "--input", SAMPLE, "--dataset", "tum", "--json", str(out), "--quiet", *args],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(out.read_text()), r


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from conftest import require_file
    require_file(DVO_RUN, "dvo_run")
    require_file(DVO_EVAL, "dvo_eval")
    tmp = tmp_path_factory.mktemp("eval_files")
    out = tmp / "dvo_run"
    r = subprocess.run([DVO_RUN, "--model", MODEL, "--input", SAMPLE, "--out", str(out), "--pose-refine", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    model, _ = evaluate(tmp, "model", "--model", MODEL, "--pose-refine")
    return {"tmp": tmp, "out": out, "model": model}


def test_dvo_runs_files_score_as_its_model_run(runs):
    files, _ = evaluate(runs["tmp"], "files", "--estimate", str(runs["out"] / "trajectory.txt"),
                        "--depth-dir", str(runs["out"] / "depth"))
    m, f = runs["model"], files
    assert f["odometry"]["poses"] == m["odometry"]["poses"] == 24
    # The trajectory file has 9 decimals: the same poses to ~1e-9.
    for k in ("ate_rmse", "ate_se3_rmse", "rpe_trans_rmse", "rpe_rot_rmse_deg", "scale"):
        assert f["odometry"][k] == pytest.approx(m["odometry"][k], rel=1e-5, abs=1e-7), k
    # The depth PNGs hold depth x 256 rounded: 1/512 of a unit at most, about 1e-3 of the depths here.
    assert f["depth"]["images"] == m["depth"]["images"] == 24
    for k in ("abs_rel", "rmse", "a1", "spearman"):
        assert f["depth"][k] == pytest.approx(m["depth"][k], abs=2e-3), k
    assert f["depth"]["abs_rel"] != m["depth"]["abs_rel"] or f["depth"]["rmse"] != m["depth"]["rmse"]


def test_the_ground_truth_as_the_estimate_scores_perfectly_and_sim3_forgives_scale(runs, tmp_path):
    gt = [l.split() for l in open(os.path.join(SAMPLE, "groundtruth.txt")) if l.strip() and not l.startswith("#")]
    exact = tmp_path / "exact.txt"
    exact.write_text("".join(" ".join(r) + "\n" for r in gt))
    scaled = tmp_path / "scaled.txt"  # every position x 2: a monocular system's unknown scale
    scaled.write_text("".join(" ".join([r[0]] + [repr(2 * float(v)) for v in r[1:4]] + r[4:]) + "\n" for r in gt))
    e, _ = evaluate(tmp_path, "exact", "--estimate", str(exact))
    s, _ = evaluate(tmp_path, "scaled", "--estimate", str(scaled))
    assert e["odometry"]["ate_rmse"] < 1e-6 and e["odometry"]["ate_se3_rmse"] < 1e-6
    assert s["odometry"]["ate_rmse"] < 1e-6 and s["odometry"]["scale"] == pytest.approx(0.5, rel=1e-6)
    # SE(3) cannot rescale: the doubled path's error is the path's own spread about its centroid.
    path = np.array([[float(v) for v in r[1:4]] for r in gt])
    spread = np.sqrt(((path - path.mean(0)) ** 2).sum(1).mean())
    assert s["odometry"]["ate_se3_rmse"] == pytest.approx(spread, rel=1e-3)
    assert e["depth"] is None or not e["depth"].get("images")


def test_frames_without_an_estimate_or_a_depth_file_are_left_out_and_counted(runs, tmp_path):
    lines = [l for l in open(runs["out"] / "trajectory.txt") if not l.startswith("#")]
    partial = tmp_path / "partial.txt"
    partial.write_text("".join(l for i, l in enumerate(lines) if i % 3 != 1))  # 8 of 24 dropped
    depth = tmp_path / "depth"
    depth.mkdir()
    for name in sorted(os.listdir(runs["out"] / "depth"))[:10]:  # by index, the first 10 frames
        (depth / name).write_bytes((runs["out"] / "depth" / name).read_bytes())
    f, r = evaluate(tmp_path, "partial", "--estimate", str(partial), "--depth-dir", str(depth))
    assert f["odometry"]["poses"] == 16 and f["depth"]["images"] == 10
    assert f["odometry"]["ate_rmse"] > 0
    res = subprocess.run([DVO_EVAL, "--input", SAMPLE, "--dataset", "tum", "--estimate", str(partial),
                          "--depth-dir", str(depth)], capture_output=True, text=True, timeout=300)
    assert "without 8 frames' poses" in res.stderr and "14 frames' depth" in res.stderr, res.stderr


def test_depth_files_named_as_the_images_are_found(runs, tmp_path):
    rgb = [l.split()[1] for l in open(os.path.join(SAMPLE, "rgb.txt")) if l.strip() and not l.startswith("#")]
    depth = tmp_path / "by_name"
    depth.mkdir()
    for i, name in enumerate(rgb):
        src = runs["out"] / "depth" / f"{i:06d}.png"
        (depth / (os.path.splitext(os.path.basename(name))[0] + ".png")).write_bytes(src.read_bytes())
    f, _ = evaluate(tmp_path, "by_name", "--depth-dir", str(depth))
    by_index, _ = evaluate(tmp_path, "by_index", "--depth-dir", str(runs["out"] / "depth"))
    assert f["depth"]["images"] == 24 and f["depth"]["abs_rel"] == by_index["depth"]["abs_rel"]


@pytest.mark.parametrize("args,message", [
    (["--model", MODEL, "--estimate", "x.txt"], "without --model"),
    (["--estimate", "x.txt", "--pose-refine"], "options of a model run"),
    (["--depth-dir", ".", "--depth-dir-scale", "0"], "--depth-dir-scale must be positive"),
])
def test_bad_combinations_are_refused(args, message):
    from conftest import require_file
    require_file(DVO_EVAL, "dvo_eval")
    r = subprocess.run([DVO_EVAL, "--input", SAMPLE, *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and message in r.stderr, (r.returncode, r.stderr)


def test_an_unreadable_estimate_names_the_file(tmp_path):
    from conftest import require_file
    require_file(DVO_EVAL, "dvo_eval")
    bad = tmp_path / "bad.txt"
    bad.write_text("not a trajectory\n")
    r = subprocess.run([DVO_EVAL, "--input", SAMPLE, "--estimate", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and str(bad) in r.stderr, r.stderr
