"""dvo_run on the inputs a user gives (docs/EVALUATION.md, "dvo_run"): every image format of the
trainer's set, frames that cannot be read, frames of another size, and the exit status that says
whether the run reached the end of its input.

The frames are data/sample_stream's first four, written by Pillow in each format; the lossless
formats must give the PNG run's depth bit for bit, grey ones the run of the grey image replicated
to colour.
"""
import os
import shutil
import subprocess

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
BUILD = os.environ.get("DVO_BUILD_DIR", os.path.join(ROOT, "build"))
DVO_RUN = os.path.join(BUILD, "tools", "dvo_run")
MODEL = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.dvo")
SAMPLE_RGB = os.path.join(ROOT, "data", "sample_stream", "rgb")
FRAMES = 4


@pytest.fixture(scope="module")
def frames():
    from conftest import require_file
    from PIL import Image
    require_file(DVO_RUN, "dvo_run")
    names = sorted(os.listdir(SAMPLE_RGB))[:FRAMES]
    return [np.asarray(Image.open(os.path.join(SAMPLE_RGB, n)).convert("RGB")) for n in names]


def write_folder(folder, images, ext, mode="RGB"):
    from PIL import Image
    os.makedirs(folder, exist_ok=True)
    for i, a in enumerate(images):
        Image.fromarray(a).convert(mode).save(os.path.join(folder, f"frame{i:03d}{ext}"))
    return folder


def run(folder, out, *extra):
    return subprocess.run([DVO_RUN, "--model", MODEL, "--input", str(folder), "--out", str(out), "--threads", "2",
                           "--quiet", *extra], capture_output=True, text=True, timeout=300)


def depths(out):
    from PIL import Image
    d = os.path.join(out, "depth")
    return [np.asarray(Image.open(os.path.join(d, n))) for n in sorted(os.listdir(d))]


def poses(out):
    return [l for l in open(os.path.join(out, "trajectory.txt")) if not l.startswith("#")]


@pytest.mark.parametrize("ext", [".ppm", ".bmp", ".tif", ".tiff", ".pnm"])
def test_lossless_formats_give_the_png_run(tmp_path, frames, ext):
    png = run(write_folder(tmp_path / "png", frames, ".png"), tmp_path / "out_png")
    assert png.returncode == 0, png.stderr
    other = run(write_folder(tmp_path / "other", frames, ext), tmp_path / "out_other")
    assert other.returncode == 0, other.stderr
    a, b = depths(tmp_path / "out_png"), depths(tmp_path / "out_other")
    assert len(a) == len(b) == FRAMES
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("ext", [".pgm", ".png", ".tif"])
def test_grey_frames_run_as_grey_replicated_to_colour(tmp_path, frames, ext):
    from PIL import Image
    grey = [np.asarray(Image.fromarray(f).convert("L")) for f in frames]
    replicated = [np.repeat(g[:, :, None], 3, axis=2) for g in grey]
    a = run(write_folder(tmp_path / "grey", grey, ext, mode="L"), tmp_path / "out_grey")
    b = run(write_folder(tmp_path / "rgb", replicated, ".png"), tmp_path / "out_rgb")
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr)
    for x, y in zip(depths(tmp_path / "out_grey"), depths(tmp_path / "out_rgb")):
        np.testing.assert_array_equal(x, y)


def test_jpeg_frames_run(tmp_path, frames):
    r = run(write_folder(tmp_path / "jpg", frames, ".jpg"), tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert len(depths(tmp_path / "out")) == FRAMES and len(poses(tmp_path / "out")) == FRAMES


def with_bad_frame(tmp_path, frames, index, content):
    """The frames as PNGs with frame `index` replaced by `content`: (the folder, that file)."""
    folder = write_folder(tmp_path / "in", frames, ".png")
    bad = os.path.join(folder, f"frame{index:03d}.png")
    with open(bad, "wb") as f:
        f.write(content)
    return folder, bad


def test_an_unreadable_frame_stops_the_run_with_status_3_naming_it(tmp_path, frames):
    folder, bad = with_bad_frame(tmp_path, frames, 2, b"\x89PNG\r\n\x1a\n truncated")
    r = run(folder, tmp_path / "out")
    assert r.returncode == 3, (r.returncode, r.stderr)
    assert bad in r.stderr and "wrote the 2 frames before it" in r.stderr, r.stderr
    assert len(depths(tmp_path / "out")) == 2 and len(poses(tmp_path / "out")) == 2


def test_skip_bad_frames_goes_on_and_reports_them(tmp_path, frames):
    folder, bad = with_bad_frame(tmp_path, frames, 1, b"")  # zero bytes
    r = run(folder, tmp_path / "out", "--skip-bad-frames")
    assert r.returncode == 0, r.stderr
    assert "skipped 1 bad frame" in r.stdout and bad in r.stdout, r.stdout
    assert len(depths(tmp_path / "out")) == FRAMES - 1
    # The skipped frame leaves no pose: the trajectory's stamps skip its time (30 Hz by name).
    stamps = [float(l.split()[0]) for l in poses(tmp_path / "out")]
    assert stamps == pytest.approx([0.0, 2 / 30, 3 / 30], abs=1e-6)


def test_a_frame_of_another_size_stops_or_is_skipped(tmp_path, frames):
    from PIL import Image
    folder = write_folder(tmp_path / "in", frames, ".png")
    path = os.path.join(folder, "frame002.png")
    Image.fromarray(frames[2]).resize((200, 150)).save(path)
    r = run(folder, tmp_path / "out")
    assert r.returncode == 3 and "200x150" in r.stderr and "160x128" in r.stderr, r.stderr
    assert len(depths(tmp_path / "out")) == 2
    r = run(folder, tmp_path / "out_skip", "--skip-bad-frames")
    assert r.returncode == 0 and "200x150" in r.stdout, (r.stderr, r.stdout)
    assert len(depths(tmp_path / "out_skip")) == FRAMES - 1


def test_a_bad_first_frame_names_itself(tmp_path, frames):
    folder, bad = with_bad_frame(tmp_path, frames, 0, b"not an image")
    r = run(folder, tmp_path / "out")
    assert r.returncode == 3 and bad in r.stderr, (r.returncode, r.stderr)
    shutil.rmtree(tmp_path / "out", ignore_errors=True)
    r = run(folder, tmp_path / "out", "--skip-bad-frames")
    assert r.returncode == 0, r.stderr
    assert len(depths(tmp_path / "out")) == FRAMES - 1


# Intrinsics files: the C++ tools read the forms models/crocodvo/data/intrinsics.py reads, with its
# plausibility rules (docs/EVALUATION.md, "dvo_run"). Frames here are 160x128.
GOOD_INTRINSICS = [
    "114.25 114.25 79.5 63.5\n",                                   # at the frames' size
    "228.5 228.5 159.5 127.5 320 256\n",                           # at twice it
    "# a comment\n114.25, 114.25, 79.5, 63.5  # commas\n",
    "[[114.25 0 79.5]\n [0 114.25 63.5]\n [0 0 1]]\n",             # a printed 3x3 matrix
    "114.25 0 79.5 0 114.25 63.5 0 0 1\n",                         # its nine numbers on one line
]
BAD_INTRINSICS = [
    ("500 500 320 240 640\n", "line 1: 5 numbers"),
    ("0.86 0.86 0.5 0.5\n", "normalised intrinsics"),
    ("20000 20000 79.5 63.5\n", "above 100x the width"),
    ("114 114 300 63.5\n", "principal point (300, 63.5) lies outside the 160x128"),
    ("114 114 79.5 nan\n", "cy not finite"),
    ("<?xml version=\"1.0\"?>\n<opencv_storage>\n", "an XML calibration"),
    ("%YAML:1.0\ncamera_matrix: !!opencv-matrix\n", "a YAML calibration"),
    ("1 0 0 0\n0 1 0 0\n0 0 1 0\n", "a 3x4 projection matrix"),
    ("114 1 79.5\n0 114 63.5\n0 0 1\n", "skew"),
    ("228 228 159.5 127.5 320 180\n", "another aspect ratio"),
    ("228 228 159.5 127.5 320.5 256\n", "positive whole pixel counts"),
    ("", "empty"),
]


def model_intrinsics(stderr):
    """fx fy cx cy at the model's resolution, from dvo_run's start-up line."""
    import re
    m = re.search(r"fx ([-\d.]+) fy ([-\d.]+) cx ([-\d.]+) cy ([-\d.]+) at 160x128", stderr)
    assert m, stderr
    return [float(x) for x in m.groups()]


def run_with_intrinsics(tmp_path, frames, text):
    """dvo_run --pose-refine on two frames with `text` as its --intrinsics file: (the file, the run)."""
    folder = write_folder(tmp_path / "in", frames[:2], ".png")
    k = tmp_path / "k.txt"
    k.write_text(text)
    return k, subprocess.run([DVO_RUN, "--model", MODEL, "--input", folder, "--out", str(tmp_path / "out"),
                              "--pose-refine", "--intrinsics", str(k)], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("text", GOOD_INTRINSICS)
def test_intrinsics_files_read_as_the_trainer_reads_them(tmp_path, frames, text):
    from crocodvo.data.intrinsics import read_intrinsics_file
    k, r = run_with_intrinsics(tmp_path, frames, text)
    assert r.returncode == 0, r.stderr
    (fx, fy, cx, cy), wh = read_intrinsics_file(str(k))
    w, h = wh or (160, 128)
    sx, sy = 160 / w, 128 / h
    want = [fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5]
    assert model_intrinsics(r.stderr) == pytest.approx(want, abs=0.006)
    assert str(k) in r.stderr  # where they came from


@pytest.mark.parametrize("text,message", BAD_INTRINSICS, ids=[m for _, m in BAD_INTRINSICS])
def test_bad_intrinsics_files_are_refused_naming_the_file(tmp_path, frames, text, message):
    k, r = run_with_intrinsics(tmp_path, frames, text)
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert str(k) in r.stderr and message in r.stderr, r.stderr
