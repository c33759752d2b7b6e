"""pytest setup for the Python tests: the models/ (crocodvo) and python/ (dvo) packages on sys.path,
2 torch threads."""
import os
import sys

import torch

_ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
sys.path.insert(0, os.path.join(_ROOT, "models"))
sys.path.insert(0, os.path.join(_ROOT, "python"))

# Debian's torch starts with one thread; the target machine has two cores.
torch.set_num_threads(2)


def require_file(path: str, what: str) -> None:
    """Fail (never skip) when a build product or bundled file a test needs is missing:
    scripts/test.sh builds and ships everything, so a missing file is a real failure."""
    import pytest
    if not os.path.exists(path):
        pytest.fail(f"{what} is missing: {path} (build with scripts/build.sh, or set DVO_BUILD_DIR)")
