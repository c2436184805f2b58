"""Evaluate a policy on many LHS episodes: one jitted call per chunk, with confidence intervals.

``evaluate(policy, scenarios, seed)`` rolls every episode to its end (``vmap`` over episodes,
``lax.scan`` over the 150 decisions), in chunks that bound memory, and returns per-episode
results and a summary: success rate with a Wilson 95 % interval, collision and timeout rates,
bucket path length (mean and SD over successful episodes, and over all), decisions.

With more than one JAX device the episodes of a chunk are sharded over a one-axis
``jax.sharding.Mesh`` (``"episodes"``); the same code runs on GPUs, TPUs and, after
``jax.distributed.initialize()``, on many hosts.
"""

from __future__ import annotations

import csv
import io
import math
import time
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from excavator_jax import collision, fileio
from excavator_jax.demos import run_chunks
from excavator_jax.env import Env, default_env
from excavator_jax.policies import Policy
from excavator_jax.scenarios import Scenarios, validate_scenarios

#: Digits kept for continuous per-episode figures in the outputs (sub-millimetre), so that
#: reports do not depend on float rounding that differs between batch sizes.
DIGITS = 4


class EpisodeResults(NamedTuple):
    """Per-episode outcomes, each ``(n,)``.

    Attributes:
      success, collided, timed_out: bool outcomes (exactly one is true).
      collided_with: ``(n, 4)`` bool over ``collision.COLLIDERS``.
      decisions: int32 decisions taken.
      path_length: metres the bucket travelled.
      min_clearance: metres, smallest clearance of the arm from the rock and the rover.
    """

    success: np.ndarray
    collided: np.ndarray
    timed_out: np.ndarray
    collided_with: np.ndarray
    decisions: np.ndarray
    path_length: np.ndarray
    min_clearance: np.ndarray


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At k = 0 and k = n the exact bounds are 0 and 1; avoid 0.9999999999999999.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def _mesh() -> Mesh | None:
    devices = jax.devices()
    if len(devices) < 2:
        return None
    return Mesh(np.asarray(devices), ("episodes",))


def rollout_episodes(
    policy: Policy,
    scenarios: Scenarios,
    seed: int,
    *,
    env: Env | None = None,
    chunk_size: int = 256,
    progress: bool = True,
) -> EpisodeResults:
    """Roll every scenario out to the end and collect per-episode outcomes."""
    env = env or default_env()
    scenarios = validate_scenarios(scenarios)
    mesh = _mesh()
    if mesh is not None:
        # Chunks must split evenly over the devices.
        chunk_size = int(math.ceil(chunk_size / mesh.size) * mesh.size)
        sharding = NamedSharding(mesh, PartitionSpec("episodes"))
        scenarios = _ShardedScenarios(scenarios, sharding)
    parts = []
    for _, _, final, _ in run_chunks(
        env, policy, scenarios, seed, chunk_size, progress, "evaluate"
    ):
        parts.append(
            EpisodeResults(
                success=np.asarray(final.success),
                collided=np.asarray(final.collided),
                timed_out=np.asarray(final.timed_out),
                collided_with=np.asarray(final.collided_with),
                decisions=np.asarray(final.t),
                path_length=np.asarray(final.path_length),
                min_clearance=np.asarray(final.min_clearance),
            )
        )
    return EpisodeResults(*(np.concatenate(xs) for xs in zip(*parts)))


class _ShardedScenarios:
    """Scenarios whose chunks are placed sharded over the mesh's episode axis."""

    def __init__(self, scenarios: Scenarios, sharding: NamedSharding):
        self._s, self._sharding = scenarios, sharding

    def __len__(self):
        return len(self._s)

    def __getitem__(self, index):
        return jax.device_put(self._s[index], self._sharding)


def summarize(results: EpisodeResults, policy_name: str, timing: dict | None = None) -> dict:
    """The evaluation summary (the ``evaluate`` JSON's contract keys, plus a few more)."""
    n = int(results.success.size)
    k = int(results.success.sum())
    ok = results.success
    paths = results.path_length
    rnd = lambda x: round(float(x), DIGITS)

    def stats(x):
        if x.size == 0:
            return {"mean": None, "sd": None}
        return {"mean": rnd(np.mean(x)), "sd": rnd(np.std(x, ddof=1) if x.size > 1 else 0.0)}

    return {
        "policy": policy_name,
        "n_episodes": n,
        "success_rate": k / n,
        "success_ci95": list(wilson_interval(k, n)),
        "collision_rate": float(results.collided.mean()),
        "timeout_rate": float(results.timed_out.mean()),
        "path_length_m": stats(paths[ok]),
        "path_length_all_m": stats(paths),
        "decisions": {
            "mean": rnd(results.decisions.mean()),
            "median": float(np.median(results.decisions)),
        },
        "collisions_with": {
            name: int(results.collided_with[:, i].sum())
            for i, name in enumerate(collision.COLLIDERS)
        },
        "min_clearance_m": {"median": rnd(np.median(results.min_clearance))},
        "timing_s": dict(timing or {}),
    }


def evaluate(
    policy: Policy,
    scenarios: Scenarios,
    seed: int,
    *,
    env: Env | None = None,
    chunk_size: int = 256,
    progress: bool = True,
) -> tuple[dict, EpisodeResults]:
    """Evaluate ``policy`` on ``scenarios``; returns ``(summary, per-episode results)``.

    The same policy, scenarios and seed give identical per-episode outcomes whatever the chunk
    size (each episode's randomness comes from its own key).
    """
    start = time.perf_counter()
    results = rollout_episodes(
        policy, scenarios, seed, env=env, chunk_size=chunk_size, progress=progress
    )
    return summarize(results, policy.name, {"total": time.perf_counter() - start}), results


def episodes_csv(results: EpisodeResults) -> str:
    """The per-episode table as CSV text."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    names = [f"collided_{c}" for c in collision.COLLIDERS]
    writer.writerow(
        [
            "episode",
            "success",
            "collided",
            "timed_out",
            *names,
            "decisions",
            "path_length_m",
            "min_clearance_m",
        ]
    )
    for i in range(results.success.size):
        writer.writerow(
            [
                i,
                int(results.success[i]),
                int(results.collided[i]),
                int(results.timed_out[i]),
                *(int(v) for v in results.collided_with[i]),
                int(results.decisions[i]),
                f"{results.path_length[i]:.{DIGITS}f}",
                f"{results.min_clearance[i]:.{DIGITS}f}",
            ]
        )
    return out.getvalue()


def write_evaluation(path: str, summary: dict, results: EpisodeResults) -> str:
    """Write the summary JSON to ``path`` and the per-episode CSV beside it; returns the CSV path."""
    csv_path = path[: -len(".json")] + "_episodes.csv" if path.endswith(".json") else path + ".csv"
    with fileio.atomic_open(csv_path, "w") as f:
        f.write(episodes_csv(results))
    fileio.write_json(path, summary)
    return csv_path


__all__: list[Any] = [
    "DIGITS",
    "EpisodeResults",
    "episodes_csv",
    "evaluate",
    "rollout_episodes",
    "summarize",
    "wilson_interval",
    "write_evaluation",
]
