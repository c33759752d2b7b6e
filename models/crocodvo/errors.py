"""Bad input, training warnings, and how the command-line tools report them.

`InputError` (a ValueError) is what the dataset loaders and readers raise for a file or option
a user can fix; its message starts with the path (or the option) and says what is wrong and
what is expected. `ImageError` and `IntrinsicsError` are its image and camera kinds.
`TrainingWarning` is what the trainer warns with when a run will not do what it looks like
(a frozen random backbone, no motion learnt): `warnings.warn`, so it shows on stderr even with
--quiet and tests can catch it.

`run_cli(prog, main, argv)` runs a tool's main and turns bad input into one line on stderr,
`PROG: error: MESSAGE`, and exit status 2 (no traceback). CROCODVO_TRACEBACK=1 in the
environment re-raises instead, for debugging.
"""
from __future__ import annotations

import os
import sys
import warnings
from typing import Callable, Optional, Sequence, Tuple, Type


class InputError(ValueError):
    """A file or option the user gave is unusable; the message names it and the fix."""


class ImageError(InputError):
    """An image file that cannot be read (missing, empty, truncated, garbage, unsupported)."""

    def __init__(self, message: str, path: Optional[str] = None):
        super().__init__(message)
        self.path = path


class IntrinsicsError(InputError):
    """Camera intrinsics (a file or --intrinsics) that are malformed or implausible."""


class TrainingWarning(UserWarning):
    """The training runs, but not as it looks: the message says why and what to change."""


def _bad_input() -> Tuple[Type[BaseException], ...]:
    from .safe_load import UnsafeCheckpointError
    return (InputError, UnsafeCheckpointError, OSError, ValueError, KeyError)


def one_line(e: BaseException) -> str:
    """The message of an exception on one line. An OSError gives 'path: reason'; an error
    re-raised from a DataLoader worker ('Caught X in DataLoader worker process N. Original
    Traceback ...') gives the original exception's message."""
    if isinstance(e, OSError) and e.filename is not None and e.strerror:
        return f"{e.filename}: {e.strerror}"
    if isinstance(e, KeyError) and len(e.args) == 1:
        return f"missing key {e.args[0]!r}"
    lines = [l for l in str(e).strip().splitlines() if l.strip()]
    if not lines:
        return type(e).__name__
    if len(lines) > 1 and lines[0].startswith("Caught "):
        last = lines[-1]
        head, sep, rest = last.partition(": ")
        return rest if sep and "." in head and " " not in head else last
    return " ".join(l.strip() for l in lines)


def warnings_as_lines(prog: str) -> None:
    """TrainingWarnings printed as 'PROG: warning: MESSAGE' (one line, no source line), always
    (not once per location); other warnings as Python prints them."""
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if isinstance(category, type) and issubclass(category, TrainingWarning):
            print(f"{prog}: warning: {message}", file=file or sys.stderr, flush=True)
        else:
            default(message, category, filename, lineno, file, line)

    if getattr(warnings.showwarning, "_crocodvo", False):
        return
    show._crocodvo = True  # type: ignore[attr-defined]
    warnings.showwarning = show
    warnings.simplefilter("always", TrainingWarning)


def report(prog: str, e: BaseException) -> int:
    print(f"{prog}: error: {one_line(e)}", file=sys.stderr, flush=True)
    return 2


def run_cli(prog: str, main: Callable[[Optional[Sequence[str]]], int],
            argv: Optional[Sequence[str]] = None,
            catch: Optional[Tuple[Type[BaseException], ...]] = None) -> int:
    """main(argv); bad input (InputError, a refused checkpoint, a missing or unreadable file,
    another ValueError) -> one line on stderr and 2."""
    try:
        return main(argv)
    except catch or _bad_input() as e:
        if os.environ.get("CROCODVO_TRACEBACK"):
            raise
        return report(prog, e)
