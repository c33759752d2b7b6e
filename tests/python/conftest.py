"""pytest setup for the Python tests: the models/ package on sys.path, 2 torch threads."""
import os
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "models"))

# Debian's torch starts with one thread; the target machine has two cores.
torch.set_num_threads(2)
