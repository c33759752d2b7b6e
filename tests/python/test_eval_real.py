"""scripts/eval_real.sh and dvo_eval --dataset visp on Debian's visp-images-data (docs/EVALUATION.md,
"Real cameras (ViSP)").

The tests that read the package fail when it is not installed (scripts/setup.sh installs it).
They run the whole script on the first frames of every
sequence and check the report against the runs' JSON, and recompute from dvo_eval's --dump what
the real-camera evaluation adds, independently in NumPy: Spearman's rank correlation, the
constant and row-prior baselines on the aligned sensor depth, and Castle-simu's ground-truth
rotation per step from its cMo files. The argument checks need nothing.
"""
import json
import os
import subprocess

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
BUILD = os.environ.get("DVO_BUILD_DIR", os.path.join(ROOT, "build"))
DVO_EVAL = os.path.join(BUILD, "tools", "dvo_eval")
SCRIPT = os.path.join(ROOT, "scripts", "eval_real.sh")
VISP = "/usr/share/visp-images-data/ViSP-images"
MODEL = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.dvo")
FRAMES = 6

@pytest.fixture
def visp_package():
    from conftest import require_file
    require_file(VISP, "visp-images-data (scripts/setup.sh installs it)")


needs_package = pytest.mark.usefixtures("visp_package")


def script(*args, env=None, **kw):
    e = dict(os.environ, DVO_BUILD_DIR=BUILD, DVO_SKIP_BUILD="1", DVO_VISP_IMAGES=VISP, **(env or {}))
    return subprocess.run(["bash", SCRIPT, *args], capture_output=True, text=True, env=e, timeout=600, **kw)


def test_unknown_argument_is_refused():
    r = script("--frobnicate")
    assert r.returncode == 2 and "unknown argument '--frobnicate'" in r.stderr


def test_report_only_needs_a_run(tmp_path):
    r = script("--report-only", env={"DVO_EVAL_REAL_OUT": str(tmp_path)})
    assert r.returncode == 1 and "run without --report-only first" in r.stderr


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    from conftest import require_file
    require_file(DVO_EVAL, "dvo_eval")
    out = tmp_path_factory.mktemp("eval_real")
    r = script(env={"DVO_EVAL_REAL_OUT": str(out), "DVO_EVAL_REAL_MAX_FRAMES": str(FRAMES)})
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-3000:]
    return out, r.stdout


def load(out, name):
    with open(os.path.join(out, name)) as f:
        return json.load(f)


@needs_package
def test_script_report_matches_the_runs(quick_run):
    out, stdout = quick_run
    report = open(out / "report.md").read()
    assert report in stdout  # printed as written
    for heading in ("**Depth**", "**Still camera: drift.**", "**Odometry against ground truth**", "**Time per frame**"):
        assert heading in report
    assert f"the first {FRAMES} frames of each sequence" in report
    summary = load(out, "summary.json")
    # the report's numbers are the runs' numbers
    castel = load(out, "json/castel.fp32.json")
    assert summary["depth"]["castel"]["trained, fp32"]["abs_rel"] == castel["depth"]["abs_rel"]
    assert f"| {castel['depth']['abs_rel']:.4f} |" in report
    simu = load(out, "json/castle-simu.fp32.json")
    assert summary["odometry"]["castle-simu"]["trained, fp32"]["ate_rmse"] == simu["odometry"]["ate_rmse"]
    int8 = load(out, "json/mbt-cube.int8.json")
    assert summary["still"]["mbt-cube: still"]["trained, int8"]["rot_mean_deg"] == \
        int8["segments"][0]["model"]["rot_mean_deg"]
    # properties that hold whatever the model does
    for seq in ("castel", "castle-simu"):
        d = summary["depth"][seq]
        assert d["constant, AbsRel-optimal per image (oracle)"]["abs_rel"] <= \
            d["constant, median-scaled"]["abs_rel"] + 1e-12  # the per-image optimum
        assert d["constant, median-scaled"]["spearman"] is None
        assert -1 <= d["trained, fp32"]["spearman"] <= 1
    assert summary["depth"]["castel"]["edge_px_mean"] < 3.5  # the alignment check
    assert summary["depth"]["castle-simu"]["edge_px_mean"] < 1.0
    for segment in summary["still"].values():
        assert segment["zero motion"]["acc_rot_deg"] == 0
    odo = summary["odometry"]["castle-simu"]
    assert odo["constant velocity (ground truth's previous step)"]["ate_rmse"] < odo["zero motion"]["ate_rmse"]
    assert summary["castle_simu_oracle"]["consistent_fraction"] > 0.95  # ground-truth depth and poses agree
    assert os.path.getsize(out / "plots" / "castel.align_000002.png") > 0
    # --report-only writes the same report again from the JSON
    os.remove(out / "report.md")
    r = script("--report-only", env={"DVO_EVAL_REAL_OUT": str(out)})
    assert r.returncode == 0, r.stderr
    assert open(out / "report.md").read() == report


def ranks(v):
    """Average ranks (ties share the mean rank), 1-based."""
    order = np.argsort(v, kind="mergesort")
    r = np.empty(len(v))
    sv = v[order]
    i = 0
    while i < len(v):
        j = i
        while j + 1 < len(v) and sv[j + 1] == sv[i]:
            j += 1
        r[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return r


def spearman(a, b):
    return float(np.corrcoef(ranks(a), ranks(b))[0, 1])


def abs_rel(g, p):
    return float(np.mean(np.abs(g - p) / g))


@needs_package
def test_rank_correlation_and_baselines_recomputed_from_the_dump(tmp_path):
    from conftest import require_file
    require_file(DVO_EVAL, "dvo_eval")
    r = subprocess.run([DVO_EVAL, "--model", MODEL, "--dataset", "visp", "--sequence", "castel", "--input", VISP,
                        "--max-frames", "3", "--baselines", "--quiet", "--json", str(tmp_path / "m.json"),
                        "--dump", str(tmp_path / "dump")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    m = json.load(open(tmp_path / "m.json"))
    med, best, row, rho_row = [], [], [], []
    for f in m["per_frame"]:
        i = f["index"]
        pred = np.load(tmp_path / "dump" / f"pred_{i:06d}.npy").astype(np.float64)
        gt = np.load(tmp_path / "dump" / f"gt_{i:06d}.npy").astype(np.float64)
        valid = (gt > 1e-3) & (gt < 10) & np.isfinite(pred) & (pred > 0)
        g, p = gt[valid], pred[valid]
        assert f["spearman"] == pytest.approx(spearman(p, g), abs=1e-9)
        med.append(abs_rel(g, np.full_like(g, np.median(g))))
        gs = np.sort(g)
        w = np.cumsum(1 / gs)
        c = np.float32(gs[np.searchsorted(w, 0.5 * w[-1])])  # eval_metrics.best_constant_abs_rel
        best.append(abs_rel(g, np.clip(np.full_like(g, c), 1e-3, 10)))
        h = gt.shape[0]
        prior = np.repeat((1 / (1 + (np.arange(h) + 0.5) / h))[:, None], gt.shape[1], axis=1)[valid]
        row.append(abs_rel(g, np.clip(prior * np.median(g) / np.median(prior), 1e-3, 10)))
        rho_row.append(spearman(prior, g))
    b = m["baselines"]["depth"]
    assert b["median_constant"]["abs_rel"] == pytest.approx(np.mean(med), rel=1e-6)
    assert b["best_constant"]["abs_rel"] == pytest.approx(np.mean(best), rel=1e-6)
    assert b["row_prior"]["abs_rel"] == pytest.approx(np.mean(row), rel=1e-5)
    assert b["row_prior"]["spearman"] == pytest.approx(np.mean(rho_row), abs=1e-9)
    assert m["depth"]["spearman"] == pytest.approx(np.mean([f["spearman"] for f in m["per_frame"]]), abs=1e-12)


def rotation_deg(T):
    """The angle of T's rotation block as docs/EVALUATION.md defines it (atan2, not the ill-conditioned
    arccos of small angles)."""
    R = T[:3, :3]
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(np.linalg.norm(axis), np.trace(R) - 1)))


@needs_package
def test_castle_simu_ground_truth_is_the_inverse_of_cmo(tmp_path):
    from conftest import require_file
    require_file(DVO_EVAL, "dvo_eval")
    r = subprocess.run([DVO_EVAL, "--model", MODEL, "--dataset", "visp", "--sequence", "castle-simu", "--input", VISP,
                        "--max-frames", "8", "--quiet", "--json", str(tmp_path / "m.json")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    seg = json.load(open(tmp_path / "m.json"))["segments"][0]["ground_truth"]
    cmo = [np.loadtxt(os.path.join(VISP, "mbt-depth", "Castle-simu", "CameraPose", f"Camera_{i:03d}.txt"))
           for i in range(1, 9)]
    steps = [cmo[i - 1] @ np.linalg.inv(cmo[i]) for i in range(1, 8)]  # (cMo_{i-1}^-1)^-1 cMo_i^-1
    assert seg["steps"] == 7
    assert seg["rot_mean_deg"] == pytest.approx(np.mean([rotation_deg(s) for s in steps]), abs=1e-6)
    assert seg["rot_mean_deg"] > 0.3  # 0.52 deg a frame over these, 1.3 over the whole sequence
