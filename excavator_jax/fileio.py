"""Atomic file output: every file the library writes appears whole or not at all.

Writers go to a temporary file in the destination's folder, then ``os.replace`` renames it into
place, so a crash, a ``kill -9`` or a full disk never leaves a half-written result behind and
never clobbers a good file with a partial one.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from typing import IO, Any


def check_writable(path: str) -> None:
    """Raise ``ValueError`` naming ``path`` if its folder is missing or not writable."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"{path}: output folder {folder!r} does not exist")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"{path}: output folder {folder!r} is not writable")


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success rename it to ``path``."""
    check_writable(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=folder)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def write_json(path: str, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_open(path, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=False)
        f.write("\n")


def read_npz(path: str, what: str) -> dict[str, Any]:
    """All arrays of a ``.npz`` file (no pickles), or a ``ValueError`` naming ``what`` and why."""
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ValueError(f"{what}: no such file {path!r}") from None
    except IsADirectoryError:
        raise ValueError(f"{what}: {path!r} is a folder, not a .npz file") from None
    except Exception as err:  # zip, header and pickle errors all mean: not such a file
        raise ValueError(
            f"{what}: cannot read {path!r} as .npz ({type(err).__name__}: {err})"
        ) from None
