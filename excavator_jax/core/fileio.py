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

from excavator_jax.core.errors import InputError


def check_writable(path: str) -> None:
    """Raise ``InputError`` naming ``path`` unless a file can be written there.

    The folder must exist, be a folder and be writable, and ``path`` itself must not be a folder.
    Called before any work, so that a long computation never ends in a failed write.
    """
    if os.path.isdir(path):
        raise InputError(f"{path}: is a folder, expected a file name")
    _check_folder(path, os.path.dirname(os.path.abspath(path)))


def check_writable_folder(path: str) -> None:
    """Raise ``InputError`` naming ``path`` unless it is, or can be made, a writable folder.

    For outputs that are folders (a checkpoint, a report): ``path`` may be missing (its parent
    must then be a writable folder) or an existing writable folder, never a file.
    """
    if os.path.exists(path):
        if not os.path.isdir(path):
            raise InputError(f"{path}: exists and is not a folder")
        _check_folder(path, os.path.abspath(path))
    else:
        _check_folder(path, os.path.dirname(os.path.abspath(path)))


def _check_folder(path: str, folder: str) -> None:
    if not os.path.exists(folder):
        raise InputError(f"{path}: output folder {folder!r} does not exist")
    if not os.path.isdir(folder):
        raise InputError(f"{path}: {folder!r} is a file, not a folder")
    if not os.access(folder, os.W_OK):
        raise InputError(f"{path}: output folder {folder!r} is not writable")


@contextlib.contextmanager
def atomic_path(path: str) -> Iterator[str]:
    """A temporary file name beside ``path``, for writers that open the file themselves (netCDF);
    on success the file is renamed to ``path``, on failure removed."""
    check_writable(path)
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=folder)
    except OSError as err:  # read-only file system, permissions, quota: name the output, not tmp
        raise InputError(f"{path}: cannot write in {folder!r} ({err.strerror or err})") from None
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        if isinstance(err, OSError):  # a full disk, a vanished folder: the output's problem
            raise InputError(f"{path}: cannot write ({err.strerror or err})") from None
        raise


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success (its contents on disk) rename it to
    ``path``."""
    with atomic_path(path) as tmp, open(tmp, mode) as f:
        yield f
        f.flush()
        os.fsync(f.fileno())


def write_json(path: str, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_open(path, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=False)
        f.write("\n")


def save_figure(fig: Any, path: str, **savefig_kwargs: Any) -> None:
    """Write a matplotlib figure as PNG, atomically (``savefig`` into the temporary file)."""
    with atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", **savefig_kwargs)


def read_json(path: str, what: str) -> Any:
    """The parsed contents of a JSON file, or a ``InputError`` naming ``what``, the file and why."""
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise InputError(f"{what}: no such file {path!r}") from None
    except IsADirectoryError:
        raise InputError(f"{what}: {path!r} is a folder, not a JSON file") from None
    except (OSError, ValueError) as err:  # ValueError: bad JSON or bad UTF-8
        raise InputError(f"{what}: cannot read {path!r} as JSON ({err})") from None


def read_npz(path: str, what: str) -> dict[str, Any]:
    """All arrays of a ``.npz`` file (no pickles), or a ``InputError`` naming ``what`` and why."""
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise InputError(f"{what}: no such file {path!r}") from None
    except IsADirectoryError:
        raise InputError(f"{what}: {path!r} is a folder, not a .npz file") from None
    except Exception as err:  # zip, header and pickle errors all mean: not such a file
        raise InputError(
            f"{what}: cannot read {path!r} as .npz ({type(err).__name__}: {err})"
        ) from None
