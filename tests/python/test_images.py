"""crocodvo.images: the one image reader of the trainer and the Python tools (Pillow, plus the
exact binary PPM/PGM reader): every format, the pixels PNGs decoded to before, and errors that
name the file. Tiny images made here (never evaluation images)."""
import glob
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from crocodvo import pngio, synthetic
from crocodvo.errors import ImageError
from crocodvo.images import IMAGE_EXTENSIONS, image_size, read_image, read_rgb, write_pnm

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SAMPLE = os.path.join(ROOT, "data", "sample_stream")


def _rgb(h=12, w=16, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


# ---- the pixels that decoded before decode the same ------------------------------------------------
def test_sample_stream_decodes_to_the_reference_decoders_pixels():
    """Pillow against pngio's decoder (the trainer's reader until now) on every PNG of the
    bundled sample stream: colour frames and 16-bit depth, bit for bit."""
    files = sorted(glob.glob(os.path.join(SAMPLE, "rgb", "*.png")) + glob.glob(os.path.join(SAMPLE, "depth", "*.png")))
    assert len(files) == 48
    for path in files:
        want = pngio.read_png(path)
        got = read_image(path)
        assert got.dtype == want.dtype and got.shape == want.shape and np.array_equal(got, want), path
        assert image_size(path) == (want.shape[1], want.shape[0])
    depth = read_image(sorted(glob.glob(os.path.join(SAMPLE, "depth", "*.png")))[0])
    assert depth.dtype == np.uint16 and depth.max() > 255  # 16 bit kept, not reduced


def test_generated_room_decodes_to_the_same_pixels(tmp_path):
    synthetic.generate_sequence(str(tmp_path / "room"), 3, 40, 32, seed=3, moving_object=True, supersample=1)
    files = sorted(glob.glob(str(tmp_path / "room" / "*" / "*.png")))
    assert len(files) == 6
    for path in files:
        assert np.array_equal(read_image(path), pngio.read_png(path)), path
    seq = synthetic.load_sequence(str(tmp_path / "room"))  # now read through crocodvo.images
    assert seq["rgb"].dtype == np.uint8 and seq["depth"].dtype == np.float32
    assert np.array_equal(seq["rgb"][1], pngio.read_png(seq["rgb_files"][1]))


@pytest.mark.parametrize("filter_type", [0, 1, 2, 3, 4, "adaptive"])
def test_png_filters_bit_depths_and_channels(tmp_path, filter_type):
    rng = np.random.default_rng(5)
    cases = {"rgb8": _rgb(7, 9), "grey8": rng.integers(0, 256, (7, 9), dtype=np.uint8),
             "grey16": np.array([[0, 1, 255, 256, 65535, 4096, 12345, 40000, 65534]] * 7, np.uint16),
             "rgba8": rng.integers(0, 256, (7, 9, 4), dtype=np.uint8),
             "greyalpha8": rng.integers(0, 256, (7, 9, 2), dtype=np.uint8)}
    for name, img in cases.items():
        p = str(tmp_path / f"{name}.png")
        pngio.write_png(p, img, filter_type=filter_type)
        got = read_image(p)
        assert got.dtype == img.dtype and np.array_equal(got, img), name
    # 16-bit colour: the trainer always used the high byte of each sample
    rgb16 = rng.integers(0, 65536, (5, 6, 3)).astype(np.uint16)
    pngio.write_png(str(tmp_path / "rgb16.png"), rgb16, filter_type=filter_type)
    assert np.array_equal(read_rgb(str(tmp_path / "rgb16.png")), (rgb16 >> 8).astype(np.uint8))


# ---- every format, grey replicated to RGB ----------------------------------------------------------
def test_formats_lossless_and_grey_to_rgb(tmp_path):
    rgb = _rgb()
    grey = rgb[:, :, 1].copy()
    for ext in (".bmp", ".tif", ".png"):
        Image.fromarray(rgb).save(tmp_path / f"c{ext}")
        Image.fromarray(grey).save(tmp_path / f"g{ext}")
        assert np.array_equal(read_rgb(str(tmp_path / f"c{ext}")), rgb), ext
        g3 = read_rgb(str(tmp_path / f"g{ext}"))
        assert g3.shape == (12, 16, 3) and all(np.array_equal(g3[:, :, k], grey) for k in range(3)), ext
        assert image_size(str(tmp_path / f"c{ext}")) == (16, 12)
    g16 = (np.arange(12 * 16, dtype=np.uint16).reshape(12, 16) * 331)
    Image.fromarray(g16, mode="I;16").save(tmp_path / "g16.tif")
    got = read_image(str(tmp_path / "g16.tif"))
    assert got.dtype == np.uint16 and np.array_equal(got, g16)
    # binary PPM / PGM, 8 and 16 bit: the stored samples, a maxval other than 255/65535 not rescaled
    write_pnm(str(tmp_path / "c.ppm"), rgb)
    write_pnm(str(tmp_path / "d.pgm"), g16)
    assert np.array_equal(read_rgb(str(tmp_path / "c.ppm")), rgb)
    assert np.array_equal(read_image(str(tmp_path / "d.pgm")), g16)
    (tmp_path / "m.pgm").write_bytes(b"P5\n# a comment\n2 1\n1023\n" + np.array([1000, 7], ">u2").tobytes())
    assert read_image(str(tmp_path / "m.pgm")).tolist() == [[1000, 7]]
    assert set(IMAGE_EXTENSIONS) >= {".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff"}


def test_jpeg_colour_and_grey(tmp_path):
    smooth = np.zeros((16, 24, 3), np.uint8)
    smooth[..., 0] = np.linspace(0, 255, 24)[None, :]
    smooth[..., 1] = np.linspace(0, 255, 16)[:, None]
    smooth[..., 2] = 128
    Image.fromarray(smooth).save(tmp_path / "c.jpg", quality=95)
    Image.fromarray(smooth[:, :, 0]).save(tmp_path / "g.jpeg", quality=95)
    c = read_rgb(str(tmp_path / "c.jpg"))
    assert c.shape == (16, 24, 3) and c.dtype == np.uint8
    assert np.abs(c.astype(int) - smooth).mean() < 3  # lossy, but the same picture
    with Image.open(tmp_path / "c.jpg") as im:
        assert np.array_equal(c, np.asarray(im.convert("RGB")))  # exactly Pillow's decoding
    g = read_rgb(str(tmp_path / "g.jpeg"))
    assert np.array_equal(g[:, :, 0], g[:, :, 2]) and np.abs(g[:, :, 0].astype(int) - smooth[:, :, 0]).mean() < 3


# ---- errors name the file and say what is wrong -----------------------------------------------------
def _bad_files(tmp_path):
    good = pngio.encode_png(_rgb())
    Image.fromarray(_rgb()).save(tmp_path / "anim.gif")
    files = {
        "truncated.png": (good[:len(good) // 2], "truncated"),
        "header_cut.png": (good[:20], "truncated or corrupt"),
        "garbage.png": (b"this is not an image at all" * 4, "not an image"),
        "empty.png": (b"", "empty file"),
        "cut.ppm": (b"P6\n16 12\n255\n" + bytes(100), "truncated PPM"),
    }
    for name, (data, _) in files.items():
        (tmp_path / name).write_bytes(data)
    os.replace(tmp_path / "anim.gif", tmp_path / "notsupported.png")
    files["notsupported.png"] = (None, "GIF images are not supported")
    return files


def test_bad_images_raise_errors_naming_the_file(tmp_path):
    for name, (_, what) in _bad_files(tmp_path).items():
        path = str(tmp_path / name)
        with pytest.raises(ImageError) as e:
            read_rgb(path)
        assert str(e.value).startswith(path + ": ") and what in str(e.value), (name, str(e.value))
        assert e.value.path == path and isinstance(e.value, ValueError)
    # image_size reads headers only: everything but a truncated PNG/JPEG body is caught there already
    for name in ("header_cut.png", "garbage.png", "empty.png", "cut.ppm", "notsupported.png"):
        with pytest.raises(ImageError, match=str(tmp_path / name)):
            image_size(str(tmp_path / name))
    assert image_size(str(tmp_path / "truncated.png")) == (16, 12)
    with pytest.raises(ImageError, match="no such file"):
        read_rgb(str(tmp_path / "missing.jpg"))


def test_dvo_convert_calibration_frames_read_through_the_same_reader(tmp_path):
    sys.path.insert(0, os.path.join(ROOT, "converter"))
    import dvo_quant
    Image.fromarray(_rgb()[:, :, 0]).save(tmp_path / "000.png")
    Image.fromarray(_rgb(seed=1)).save(tmp_path / "001.jpg", quality=90)
    frames, names = dvo_quant.load_frames(str(tmp_path), 0)
    assert names == ["000.png", "001.jpg"] and all(f.shape == (12, 16, 3) and f.dtype == np.uint8 for f in frames)
    (tmp_path / "002.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"x" * 10)
    with pytest.raises(ValueError, match="002.png: a PNG signature but a truncated or corrupt header"):
        dvo_quant.load_frames(str(tmp_path), 0)
    r = subprocess.run([os.path.join(ROOT, "converter", "dvo_convert"),
                        os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.pth"), "-o", str(tmp_path / "x.dvo"),
                        "--precision", "int8", "--calibrate", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "002.png" in r.stderr and "Traceback" not in r.stderr, r.stderr
