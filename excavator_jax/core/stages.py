"""Long runs in stages: each stage's output on disk, its time kept, a killed run resumed.

``reproduce`` and ``study`` are sequences of stages (scenarios, demonstrations, fits, ...). Each
stage writes its output under ``DIR/stages``; a rerun with the same arguments skips the stages
whose output exists, so a killed run continues where it stopped, and its results equal an
uninterrupted run's. ``versions()`` is what the reports print about the machine.
"""

from __future__ import annotations

import json
import os
import platform
import threading
import time
from importlib import metadata

from tqdm.auto import tqdm

from excavator_jax.core import fileio
from excavator_jax.core.cache import relieve_memory_maps

__all__ = ["Stages", "remove", "timed", "versions"]


def versions() -> dict[str, str]:
    """The versions of the packages the results depend on, Python's, and the machine."""
    out = {}
    for pkg in (
        "jax",
        "jaxlib",
        "mujoco",
        "mujoco-mjx",
        "blackjax",
        "optax",
        "flax",
        "numpy",
        "scipy",
    ):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "absent"
    out["python"] = platform.python_version()
    out["machine"] = f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}"
    return out


class Stages:
    """Stage bookkeeping: output paths under ``DIR/stages``, timings, and resume.

    A stage's time is the seconds spent on it over every run that worked on it (kept in
    ``stages/timing.json``), so a resumed run reports what its results cost, not only the time
    the last run needed to pick them up. Without ``write`` (the processes of a run other than
    process 0) nothing is written, the times kept in memory.
    """

    def __init__(self, out_dir: str, args: dict, *, write: bool = True):
        self.dir, self.write = os.path.join(out_dir, "stages"), write
        self._lock = threading.Lock()
        self.timing: dict[str, float] = {}
        if not write:  # a process of a run other than process 0: it reads, process 0 keeps
            return
        os.makedirs(self.dir, exist_ok=True)
        stamp = os.path.join(self.dir, "args.json")
        args = json.loads(json.dumps(args))  # as the stamp reads back: tuples are lists there
        if os.path.exists(stamp):
            with open(stamp) as f:
                if json.load(f) != args:
                    # Different arguments: the finished stages are not ours to reuse.
                    for name in os.listdir(self.dir):
                        remove(os.path.join(self.dir, name))
        fileio.write_json(stamp, args)
        if os.path.exists(self.path("timing.json")):
            with open(self.path("timing.json")) as f:
                self.timing = json.load(f)

    def add_time(self, name: str, seconds: float) -> None:
        with self._lock:  # stages may run in threads side by side
            self.timing[name] = round(self.timing.get(name, 0.0) + seconds, 3)
            if self.write:
                fileio.write_json(self.path("timing.json"), self.timing)

    def path(self, name: str) -> str:
        return os.path.join(self.dir, name)

    def done(self, name: str) -> bool:
        return os.path.exists(self.path(name))


def remove(path: str) -> None:
    """Remove a file, or a folder and everything in it."""
    if os.path.isdir(path):
        for name in os.listdir(path):
            remove(os.path.join(path, name))
        os.rmdir(path)
    else:
        os.remove(path)


def timed(stages: Stages, name: str, bar: tqdm, *, relieve: bool = True):
    """A context that adds the time spent in it to stage ``name`` and advances ``bar``; then,
    with ``relieve``, :func:`relieve_memory_maps` (not while another thread compiles)."""

    class _Timer:
        def __enter__(self):
            bar.set_postfix_str(name)
            self.t = time.perf_counter()

        def __exit__(self, *exc):
            # Time spent on a stage counts even when the run dies in it (it is resumed).
            stages.add_time(name, time.perf_counter() - self.t)
            if exc[0] is None:
                bar.update(1)
                if relieve:
                    relieve_memory_maps()

    return _Timer()
