"""The evaluations of ``reproduce``: blocks of runs, and one agent family's blocks in one call.

A block is the runs of one agent under one decoding on one episode set; a family (the expert,
the IRL agents, BC) runs all its blocks in one call of the protocol's shared pool program, in
chunks of one size, and each block's outcomes are kept as a stage of their own.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any, NamedTuple

import jax
import numpy as np

from excavator_jax.core import fileio
from excavator_jax.core.keys import concat_keys, episode_keys
from excavator_jax.core.stages import Stages, remove
from excavator_jax.runs import evaluation
from excavator_jax.sim.env import Env

__all__ = ["Block", "evaluate_family", "family_chunk"]


class Block(NamedTuple):
    """The runs of one agent under one decoding on one episode set (``paper`` or ``lhs``)."""

    agent: str
    decoding: str
    part: str
    scenarios: Any

    @property
    def n(self) -> int:
        return len(self.scenarios)

    @property
    def stage(self) -> str:
        return f"{self.part}_{self.agent}_{self.decoding}"


def family_chunk(runs: int, chunk_size: int) -> int:
    """The chunk size of a family's ``runs``. Every chunk ends in a tail of slots with nothing
    left to run: the runs in as few chunks as memory allows (up to 4 of ``chunk_size`` each),
    all of one size."""
    chunks = -(-runs // (4 * chunk_size))
    return -(-runs // chunks)


def evaluate_family(
    stages: Stages,
    family: str,
    blocks: list[Block],
    make_policy,
    *,
    seed: int,
    env: Env,
    slots: int,
    mask: str | None,
    chunk: int,
) -> dict:
    """Every block of one agent family in one call (one compiled program), resuming.

    Each block's outcomes go to ``DIR/stages/eval_<part>_<agent>_<decoding>.json`` (and its CSV),
    the ``paper`` blocks' joint paths to ``traj_...npz`` for the figures. Episode ``i`` of a
    block uses ``episode_keys(seed, n)[i]``, as ``excavator-jax evaluate --seed`` on that set
    alone would. ``make_policy(todo, greedy)`` builds the family's agent for the runs of the
    blocks ``todo`` (``greedy``: a flag per run); ``chunk`` the chunk and queue size of the
    call (every family uses one, so that their chunks are one compiled program), ``slots`` the
    pool's and ``mask`` the evaluations' mask variant (``EnvConfig.mask`` when None). Returns
    ``{block.stage: summary}``.
    """
    path = lambda b: stages.path(f"eval_{b.stage}.json")
    todo = [b for b in blocks if not os.path.exists(path(b))]
    todo.sort(key=lambda b: b.part != "paper")  # the paper blocks first: their paths are kept
    if todo:
        scenarios = jax.tree.map(lambda *xs: np.concatenate(xs), *[b.scenarios for b in todo])
        keys = concat_keys(episode_keys(seed, b.n) for b in todo)
        greedy = np.concatenate([np.full(b.n, b.decoding == "greedy") for b in todo])
        policy = make_policy(todo, greedy)
        kept = sum(b.n for b in todo if b.part == "paper")
        partial = stages.path(f"eval_{family}.partial")
        start = time.perf_counter()
        results, traj = evaluation.rollout_episodes(
            policy,
            scenarios,
            seed,
            env=env,
            chunk_size=chunk,
            slots=slots,
            queue=chunk,
            trajectories=kept,
            checkpoint=partial,
            keys=keys,
            mask=mask,
        )
        timing = {"call_total": round(time.perf_counter() - start, 3), "call_runs": len(greedy)}
        offset = 0
        for b in todo:
            cut = slice(offset, offset + b.n)
            offset += b.n
            part = evaluation.EpisodeResults(*(np.asarray(x)[cut] for x in results))
            if b.part == "paper":
                with fileio.atomic_open(stages.path(f"traj_{b.stage}.npz")) as f:
                    np.savez(f, qpos=traj.qpos[cut], lengths=part.decisions)
            summary = evaluation.summarize(
                part, policy.name, timing, b.decoding, mask or env.config.mask
            )
            summary["success"] = part.success.astype(int).tolist()
            summary["collided"] = part.collided.astype(int).tolist()
            evaluation.write_evaluation(path(b), summary, part)
        remove(partial)
    out = {}
    for b in blocks:
        with open(path(b)) as f:
            out[b.stage] = json.load(f)
    return out
