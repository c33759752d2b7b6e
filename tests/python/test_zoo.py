"""The bundled demo model is what scripts/make_zoo.sh makes, byte for byte."""
import os
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_zoo_model_regenerates_identically(tmp_path):
    out = tmp_path / "zoo.dvo"
    subprocess.run(["bash", os.path.join(ROOT, "scripts", "make_zoo.sh"), str(out)], check=True,
                   capture_output=True)
    committed = open(os.path.join(ROOT, "models", "zoo", "crocodvo-small-dpt-ad.dvo"), "rb").read()
    assert out.read_bytes() == committed
