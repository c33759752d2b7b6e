"""Restricted loading of torch.save files: checkpoints, pose priors, anything the project reads.

A .pth / .pt file is a pickle, and unpickling calls whatever callable the file names: a crafted
checkpoint runs code when plain `torch.load` reads it. `load_checkpoint` unpickles with an
allow-list instead: every global a file names (the only way a pickle reaches a callable) must be
one of `allowed_globals()`, else the load stops, before the global is called, with
`UnsafeCheckpointError` naming it. Allowed:

  tensors and storages   what torch's own weights-only loader allows (torch._utils rebuild
                         functions, torch.Tensor / Parameter / Size / dtypes / storage and tensor
                         classes, torch.serialization._get_layout) and torch.device
  containers, numbers    collections.OrderedDict; builtins set, frozenset, bytes, bytearray,
                         complex (dict, list, tuple, str, int, float, bool and None need no global)
  argparse.Namespace     the 'args' of official CroCo pretraining checkpoints
  numpy arrays           numpy.core.multiarray._reconstruct, numpy.ndarray, numpy.dtype: the
                         numpy random state in the trainer's checkpoints ('rng')
  _codecs.encode         latin-1 only: how pickle protocol 2 (torch.save's) writes bytes, such as
                         a numpy array's data

TorchScript archives (which torch.load hands to torch.jit.load) are refused as well.

torch 1.13's `torch.load` ignores its `pickle_module` argument unless weights_only=True (it sets
pickle_module = pickle), and weights_only=True refuses argparse.Namespace and numpy arrays. So
this module calls torch's own readers of the two formats, `torch.serialization._load` (zip,
the default since torch 1.6) and `_legacy_load` (`_use_new_zipfile_serialization=False`, and
the older tar layout), with a restricted pickle module: both subclass its Unpickler, whose
find_class is the check, and the legacy reader unpickles its headers with its `load`.
"""
from __future__ import annotations

import argparse
import codecs
import collections
import functools
import importlib
import os
import pickle
import types
from typing import Any, Callable, Dict, Tuple

__all__ = ["UnsafeCheckpointError", "allowed_globals", "load_checkpoint"]

WHAT_IT_MAY_HOLD = ("may only hold tensors, containers, numbers, strings, argparse.Namespace and numpy arrays "
                    "(unpickling anything else could run code)")


class UnsafeCheckpointError(pickle.UnpicklingError):
    """A file that names a global outside the allow-list, or a TorchScript archive. `name` is the
    refused global ('posix.system'), None for a TorchScript archive."""

    def __init__(self, message: str, name: str = None):
        super().__init__(message)
        self.name = name


class _Refused(Exception):
    def __init__(self, name: str):
        super().__init__(name)
        self.name = name


def _latin1_encode(text, encoding="utf-8", errors="strict"):
    """_codecs.encode as pickle protocol 2 uses it for bytes: (str, 'latin1') only."""
    if type(text) is not str or encoding not in ("latin1", "latin-1") or errors != "strict":
        raise _Refused(f"_codecs.encode with encoding {encoding!r}")
    return codecs.encode(text, "latin1")


def _numpy_globals() -> Dict[Tuple[str, str], Any]:
    import numpy as np
    try:  # numpy >= 2 (numpy.core is a deprecated alias there)
        multiarray = importlib.import_module("numpy._core.multiarray")
    except ImportError:
        multiarray = importlib.import_module("numpy.core.multiarray")
    out = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
    # numpy 1 writes numpy.core.multiarray, numpy 2 numpy._core.multiarray: the same function.
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(module, "_reconstruct")] = multiarray._reconstruct
    return out


@functools.lru_cache(maxsize=1)
def _allowed() -> Dict[Tuple[str, str], Any]:
    import torch
    import torch._utils as tu
    rc: Dict[Tuple[str, str], Any] = {
        ("collections", "OrderedDict"): collections.OrderedDict,
        ("argparse", "Namespace"): argparse.Namespace,
        ("_codecs", "encode"): _latin1_encode,
        ("torch", "Tensor"): torch.Tensor,
        ("torch", "Size"): torch.Size,
        ("torch", "device"): torch.device,
        ("torch.nn.parameter", "Parameter"): torch.nn.Parameter,
        ("torch.serialization", "_get_layout"): torch.serialization._get_layout,
    }
    # Protocol 2 (torch.save's) names builtins '__builtin__' (Python 2's name), 3+ 'builtins'.
    for module in ("builtins", "__builtin__"):
        for t in (set, frozenset, bytes, bytearray, complex):
            rc[(module, t.__name__)] = t
    for name in dir(torch):
        if isinstance(getattr(torch, name, None), torch.dtype):
            rc[("torch", name)] = getattr(torch, name)
    for cls in list(torch._tensor_classes) + list(torch._storage_classes):
        rc[(cls.__module__, cls.__name__)] = cls
    for name in ("_rebuild_tensor", "_rebuild_tensor_v2", "_rebuild_parameter", "_rebuild_sparse_tensor",
                 "_rebuild_sparse_csr_tensor", "_rebuild_meta_tensor_no_storage"):
        if hasattr(tu, name):
            rc[("torch._utils", name)] = getattr(tu, name)
    rc.update(_numpy_globals())
    return rc


def allowed_globals() -> Tuple[str, ...]:
    """The allow-list, as 'module.name' strings."""
    return tuple(sorted(f"{m}.{n}" for m, n in _allowed()))


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        # Resolved from the allow-list itself, never imported by name: what is returned is
        # exactly what was allowed, whatever the pickle protocol's name mapping would do.
        obj = _allowed().get((module, name))
        if obj is None:
            raise _Refused(f"{module}.{name}")
        return obj


def _restricted_load(file, **kwargs):
    return _RestrictedUnpickler(file, **kwargs).load()


# What torch.serialization's readers take as pickle_module: they subclass .Unpickler and the
# legacy reader calls .load; __name__ is checked for 'dill'.
_PICKLE_MODULE = types.ModuleType("crocodvo_restricted_pickle")
_PICKLE_MODULE.Unpickler = _RestrictedUnpickler
_PICKLE_MODULE.load = _restricted_load
_PICKLE_MODULE.UnpicklingError = pickle.UnpicklingError


def _torch_readers() -> Tuple[Callable, ...]:
    import torch.serialization as ts
    names = ("_open_file_like", "_is_zipfile", "_open_zipfile_reader", "_is_torchscript_zip", "_load",
             "_legacy_load")
    missing = [n for n in names if not hasattr(ts, n)]
    if missing:
        import torch
        raise RuntimeError(f"crocodvo.safe_load: torch {torch.__version__} has no torch.serialization."
                           f"{', '.join(missing)} (written against torch 1.13)")
    return tuple(getattr(ts, n) for n in names)


def load_checkpoint(src, kind: str = "checkpoint") -> Any:
    """torch.load(src, map_location='cpu') restricted to `allowed_globals()`. src: a path or a
    binary file object. kind names the file in messages ('checkpoint', 'pose prior').
    Raises UnsafeCheckpointError for a refused global or a TorchScript archive; other errors
    (missing file, corrupt archive) are torch's."""
    open_file_like, is_zipfile, open_zipfile_reader, is_torchscript_zip, load_zip, load_legacy = _torch_readers()
    if isinstance(src, (str, os.PathLike)):
        src = os.fspath(src)
        label = src
    else:
        label = getattr(src, "name", None) or f"<{kind}>"
    try:
        with open_file_like(src, "rb") as f:
            if is_zipfile(f):
                with open_zipfile_reader(f) as zf:
                    if is_torchscript_zip(zf):
                        raise UnsafeCheckpointError(
                            f"{label}: refused to load a TorchScript archive as a {kind} (loading it runs its code)")
                    return load_zip(zf, "cpu", _PICKLE_MODULE, encoding="utf-8")
            return load_legacy(f, "cpu", _PICKLE_MODULE, encoding="utf-8")
    except _Refused as e:
        raise UnsafeCheckpointError(f"{label}: refused to load '{e.name}': a {kind} {WHAT_IT_MAY_HOLD}",
                                    name=e.name) from None
