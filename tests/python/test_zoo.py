"""The bundled models are what their scripts make: the random-weight demo model (scripts/make_zoo.sh)
and the trained model's .dvo files (the conversion step of scripts/make_trained_model.sh), byte
for byte."""
import os
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_zoo_model_regenerates_identically(tmp_path):
    out = tmp_path / "zoo.dvo"
    subprocess.run(["bash", os.path.join(ROOT, "scripts", "make_zoo.sh"), str(out)], check=True,
                   capture_output=True)
    committed = open(os.path.join(ROOT, "models", "zoo", "crocodvo-small-dpt-ad.dvo"), "rb").read()
    assert out.read_bytes() == committed


TRAINED_PTH = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained.pth")


def test_trained_model_files_are_the_conversion_of_its_checkpoint(tmp_path):
    # scripts/make_trained_model.sh trains the checkpoint (about 3 hours) and converts it; the
    # conversion part is checked here: both shipped .dvo files, byte for byte.
    convert = os.path.join(ROOT, "converter", "dvo_convert.py")
    for name, extra in (("crocodvo-small-trained.dvo", []), ("crocodvo-small-trained-int8.dvo",
                        ["--precision", "int8", "--auto-precision", "--calibrate", os.path.join(ROOT, "data", "sample_stream", "rgb")])):
        out = tmp_path / name
        subprocess.run(["/usr/bin/python3", convert, TRAINED_PTH, "-o", str(out), "--quiet"] + extra, check=True,
                       capture_output=True)
        committed = open(os.path.join(ROOT, "models", "zoo", name), "rb").read()
        assert out.read_bytes() == committed, name
