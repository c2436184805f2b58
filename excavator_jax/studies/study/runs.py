"""The study's episode runs: who plays which held-out episodes, under which masks and decoding.

A :class:`Runs` plan lists blocks of runs (an agent label, the held-out episodes it plays, the
masks); :func:`evaluate_runs` rolls a plan out in one call of one compiled agent (resuming from
finished chunks) and cuts the outcomes back into blocks. Every run plays held-out episode ``i``
with that episode's key, so runs of different agents on episode ``i`` form pairs.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from excavator_jax.core import fileio, processes
from excavator_jax.core.cache import relieve_memory_maps
from excavator_jax.core.keys import take_keys
from excavator_jax.core.stages import remove
from excavator_jax.runs import evaluation

__all__ = ["FIELDS", "Runs", "evaluate_runs"]

#: The episode outcomes kept per (agent, decoding, mask, seed).
FIELDS = ("success", "collided", "timed_out", "path_length")


class Runs:
    """A plan of episode runs on the held-out set: who plays which episodes, under which masks
    and which decoding.

    Every run plays held-out episode ``i`` with that episode's key, so runs of different agents
    on episode ``i`` form pairs. ``add`` appends a block of runs (every mask x every episode);
    ``split`` cuts one evaluation's results back into blocks.
    """

    def __init__(self):
        self.blocks: list[tuple[tuple, np.ndarray, tuple[str, ...]]] = []
        self.thetas: list[dict] = []
        self.flags: list[np.ndarray] = []

    def add(
        self,
        label: tuple,
        episodes: np.ndarray,
        masks,
        theta: dict | None = None,
        greedy: bool = False,
    ) -> None:
        """Runs of ``label`` on ``episodes`` under each of ``masks``, decoded greedily or by
        sampling; ``theta`` one θ, or a batch (episode ``i`` acts with ``θ[i mod K]``)."""
        self.blocks.append((label, episodes, tuple(masks)))
        per = np.tile(episodes, len(masks))
        self.flags.append(np.full(per.size, bool(greedy)))
        if theta is None:
            return
        if np.ndim(theta["eta"]) == 0:
            theta = {k: np.asarray(v)[None] for k, v in theta.items()}
        rows = per % np.shape(theta["eta"])[0]
        self.thetas.append({k: np.asarray(v)[rows] for k, v in theta.items()})

    def layout(self, keys) -> tuple[np.ndarray, Any, np.ndarray]:
        """(held-out episode, key, mask name) of every run, block by block, mask-major."""
        index = np.concatenate([np.tile(e, len(m)) for _, e, m in self.blocks])
        masks = np.concatenate([np.repeat(np.asarray(m), e.size) for _, e, m in self.blocks])
        return index, take_keys(keys, index), masks

    def theta(self) -> dict:
        """Every run's θ, ``(runs, ...)`` per leaf."""
        return {k: np.concatenate([t[k] for t in self.thetas]) for k in ("r", "gamma", "eta")}

    def greedy(self) -> np.ndarray:
        """``(runs,)`` bool: the runs decoded greedily."""
        return np.concatenate(self.flags)

    def split(self, results: evaluation.EpisodeResults) -> dict[tuple, dict]:
        """``{(*label, mask): {field: (episodes,)}}``."""
        out, start = {}, 0
        for label, episodes, masks in self.blocks:
            for mask in masks:
                sl = slice(start, start + episodes.size)
                out[(*label, mask)] = {f: np.asarray(getattr(results, f))[sl] for f in FIELDS}
                start += episodes.size
        return out


def evaluate_runs(stages, name, policy, heldout, runs, keys, config, env) -> dict:
    """Roll the planned runs out (resuming from finished chunks) into ``stages/NAME.npz``.

    Over many processes (``core.processes``) the chunks are shared, process 0 decides whether
    the stage is done and writes it."""
    procs = processes.current()
    path = stages.path(f"{name}.npz")
    if procs.broadcast(os.path.exists(path), f"study/{name}"):
        with np.load(path) as f:
            return runs.split(evaluation.EpisodeResults(**{k: f[k] for k in f.files}))
    relieve_memory_maps()  # a study compiles many programs in one process
    index, run_keys, masks = runs.layout(keys)
    results = evaluation.rollout_episodes(
        policy,
        heldout[index],
        0,
        env=env,
        chunk_size=config.chunk_size,
        slots=config.slots,
        queue=config.chunk_size,  # every call of the study on one program
        progress=False,
        checkpoint=stages.path(f"{name}.partial"),
        keys=run_keys,
        mask=masks,
    )
    if procs.main:
        with fileio.atomic_open(path) as f:
            np.savez(f, **{k: np.asarray(v) for k, v in results._asdict().items()})
        remove(stages.path(f"{name}.partial"))
    return runs.split(results)
