"""The bundled models are what their scripts make: the random-weight demo model (scripts/make_zoo.sh)
and the trained model's .dvo files (the conversion step of scripts/make_trained_model.sh), byte
for byte (the int8 file's activation scales, made by a float forward pass, within a few ulps)."""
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


# The int8 file's activation scales come from a float forward pass over the calibration frames
# (their maxima): PyTorch's CPU kernels sum in another order on another CPU (AVX2 against AVX-512),
# which moves a maximum by a few float32 ulps. Measured on an AVX2-only AMD EPYC against the file
# made on an AVX-512 machine: 30 of the activation scales differ, by at most 2.5e-7 relative, and
# nothing else does (docs/RELIABILITY.md). 1e-6 is about ten ulps; any change of the recipe, the
# calibration frames or a layer's precision changes a weight, a dtype or a scale far more.
ACTIVATION_SCALE_REL = 1e-6


def _dvo_format():
    import sys
    conv = os.path.join(ROOT, "converter")
    if conv not in sys.path:
        sys.path.insert(0, conv)
    import dvo_format
    return dvo_format


def _assert_same_conversion(made, shipped, name):
    """Every byte of the two files but the activation scales equal; those within a few ulps."""
    import numpy as np
    dvo_format = _dvo_format()

    a, b = dvo_format.read_dvo(str(made)), dvo_format.read_dvo(str(shipped))
    assert a.hparams == b.hparams and list(a.tensors) == list(b.tensors), name
    strings = ("name", "variant", "producer", "description")   # the meta's table is the entries below
    assert {f: a.meta[f] for f in strings} == {f: b.meta[f] for f in strings}, name
    assert a.preamble["file_size"] == b.preamble["file_size"], name
    for k in a.tensors:
        ta, tb = np.asarray(a.tensors[k]), np.asarray(b.tensors[k])
        assert ta.dtype == tb.dtype and ta.shape == tb.shape and np.array_equal(ta, tb), (name, k)
        ea, eb = a.entry(k), b.entry(k)
        assert {f: v for f, v in ea.items() if f != "quant"} == {f: v for f, v in eb.items() if f != "quant"}, (name, k)
        qa, qb = ea["quant"], eb["quant"]
        assert (qa is None) == (qb is None), (name, k)
        if qa is None:
            continue
        assert set(qa) == set(qb), (name, k)
        for f in qa:
            va, vb = qa[f], qb[f]
            if f == "input_scale" and va is not None and vb is not None:
                assert abs(va - vb) <= ACTIVATION_SCALE_REL * abs(vb), (name, k, va, vb)
            elif isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
                assert np.array_equal(va, vb), (name, k, f)
            else:
                assert va == vb, (name, k, f)


def test_trained_model_files_are_the_conversion_of_its_checkpoint(tmp_path):
    # scripts/make_trained_model.sh trains the checkpoint (about 3 hours) and converts it; the
    # conversion part is checked here: the fp32 file byte for byte, the int8 file byte for byte
    # but for its activation scales (above).
    convert = os.path.join(ROOT, "converter", "dvo_convert.py")
    for name, extra in (("crocodvo-small-trained.dvo", []), ("crocodvo-small-trained-int8.dvo",
                        ["--precision", "int8", "--auto-precision", "--calibrate", os.path.join(ROOT, "data", "sample_stream", "rgb")])):
        out = tmp_path / name
        subprocess.run(["/usr/bin/python3", convert, TRAINED_PTH, "-o", str(out), "--quiet"] + extra, check=True,
                       capture_output=True)
        shipped = os.path.join(ROOT, "models", "zoo", name)
        if "--precision" not in extra:
            assert out.read_bytes() == open(shipped, "rb").read(), name
        else:
            _assert_same_conversion(out, shipped, name)


def test_conversion_check_catches_a_changed_scale_or_weight(tmp_path):
    """The int8 comparison above fails on what a different conversion would change."""
    import numpy as np
    import pytest
    dvo_format = _dvo_format()

    shipped = os.path.join(ROOT, "models", "zoo", "crocodvo-small-trained-int8.dvo")
    data = bytearray(open(shipped, "rb").read())
    f = dvo_format.read_dvo(shipped)
    name = next(k for k in f.tensors if f.entry(k)["quant"] is not None and f.entry(k)["quant"].get("input_scale"))
    e = f.entry(name)
    weight = bytearray(data)
    weight[f.preamble["data_offset"] + e["data_offset"]] ^= 0x01   # one int8 weight, one step
    changed = tmp_path / "weight.dvo"
    changed.write_bytes(bytes(weight))
    with pytest.raises(AssertionError):
        _assert_same_conversion(changed, shipped, "weight")
    scale = np.float32(e["quant"]["input_scale"])
    at = bytes(data).find(scale.tobytes(), 64, f.preamble["data_offset"])
    assert at > 0
    bumped = bytearray(data)
    bumped[at:at + 4] = np.float32(scale * (1 + 1e-4)).tobytes()   # a calibration 1e-4 away
    changed.write_bytes(bytes(bumped))
    with pytest.raises(AssertionError):
        _assert_same_conversion(changed, shipped, "scale")
    _assert_same_conversion(shipped, shipped, "itself")
