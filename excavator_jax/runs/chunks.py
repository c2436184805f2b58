"""An evaluation's chunks: kept on disk so that a killed run resumes, shared over processes.

* :class:`Checkpoint`: the finished chunks of one run in a folder (each file written
  atomically, a run with another stamp starting afresh);
* :func:`run_chunks`: every chunk of a run, those the checkpoint kept read back, the others run
  in turn over the run's processes (``core.processes``): every process receives every chunk,
  process 0 alone reads and writes the checkpoint.

A chunk is ``(results, trajectory)``: per-episode outcomes (a ``NamedTuple`` of arrays, the
caller's type) and the recorded ``Trajectory`` or ``None``.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Sequence

import numpy as np
from tqdm.auto import tqdm

from excavator_jax.core import fileio, processes
from excavator_jax.runs.pool import Trajectory

__all__ = [
    "Checkpoint",
    "chunk_arrays",
    "chunk_from_arrays",
    "chunk_from_bytes",
    "chunk_to_bytes",
    "run_chunks",
]


def chunk_arrays(chunk) -> dict[str, np.ndarray]:
    """A finished chunk as flat arrays: a checkpoint file's, or what another process receives
    (a ``None`` field of the results left out)."""
    results, traj = chunk
    arrays = {k: v for k, v in results._asdict().items() if v is not None}
    if traj is not None:
        arrays.update({f"traj.{f}": v for f, v in traj._asdict().items()})
    return arrays


def chunk_from_arrays(arrays, results_type) -> tuple:
    """The chunk of :func:`chunk_arrays`, its results a ``results_type``.

    Raises:
      ValueError: a field is missing (an earlier library's checkpoint).
    """
    missing = [f for f in results_type._fields if f not in arrays]
    if missing:
        raise ValueError(f"an evaluation chunk without {', '.join(missing)}")
    results = results_type(*(arrays[f] for f in results_type._fields))
    traj = None
    if "traj.qpos" in arrays:
        traj = Trajectory(*(arrays[f"traj.{f}"] for f in Trajectory._fields))
    return results, traj


def chunk_to_bytes(chunk) -> bytes:
    """A finished chunk as ``.npz`` bytes, what another process receives."""
    return processes.arrays_to_bytes(chunk_arrays(chunk))


def chunk_from_bytes(data: bytes, results_type) -> tuple:
    """The chunk of :func:`chunk_to_bytes`, its results a ``results_type``."""
    return chunk_from_arrays(processes.arrays_from_bytes(data), results_type)


class Checkpoint:
    """Finished chunks kept in a folder, so that a killed evaluation resumes where it stopped.

    ``stamp`` identifies the run (policy, scenarios, seed, chunk size, and whatever the caller
    adds); chunks of a run with another stamp are discarded. Each chunk file appears atomically.
    """

    def __init__(self, folder: str, stamp: dict, results_type):
        self.folder, self.results_type = folder, results_type
        os.makedirs(folder, exist_ok=True)
        path = os.path.join(folder, "stamp.json")
        previous = None
        if os.path.exists(path):
            try:
                with open(path) as f:
                    previous = json.load(f)
            except (OSError, ValueError):
                previous = None
        if previous != stamp:
            # Another run's chunks: not ours to reuse.
            for name in os.listdir(folder):
                os.remove(os.path.join(folder, name))
            fileio.write_json(path, stamp)

    def _path(self, start: int) -> str:
        return os.path.join(self.folder, f"chunk_{start:08d}.npz")

    def load(self, start: int):
        path = self._path(start)
        if not os.path.exists(path):
            return None
        try:
            return chunk_from_arrays(fileio.read_npz(path, "evaluation chunk"), self.results_type)
        except ValueError:
            return None  # unreadable, or an earlier library's chunk without a field: run again

    def save(self, start: int, results, traj) -> None:
        with fileio.atomic_open(self._path(start)) as f:
            np.savez(f, **chunk_arrays((results, traj)))


def run_chunks(
    starts: Sequence[int],
    run: Callable[[int], tuple],
    store: Checkpoint | None,
    results_type,
    progress: bool,
) -> dict[int, tuple]:
    """``{start: chunk}`` of every chunk: those ``store`` kept, the others ``run(start)``,
    shared over the run's processes (the chunks left in turn, every process receiving all);
    process 0 alone reads and writes ``store`` (``None`` on the others, or without one)."""
    procs = processes.current()
    kept = {}
    if store is not None and procs.main:
        kept = {s: c for s in starts if (c := store.load(s)) is not None}
    finished = procs.broadcast(sorted(kept), "chunks/finished")
    if finished and progress and procs.main:
        print(
            f"evaluate: resuming: {len(finished)} of {len(starts)} chunks finished", file=sys.stderr
        )
    encode, decode = chunk_to_bytes, lambda data: chunk_from_bytes(data, results_type)
    shared = procs.share(finished, kept.get, encode, decode, "chunks/kept", main=True)
    done = dict(zip(finished, shared))
    todo = [s for s in starts if s not in done]
    bar = tqdm(total=len(todo), desc="evaluate", disable=not progress, unit="chunk", leave=False)
    for start, chunk in zip(todo, procs.share(todo, run, encode, decode, "chunks/run")):
        if store is not None:
            store.save(start, *chunk)
        done[start] = chunk
        bar.update(1)
    bar.close()
    return done
