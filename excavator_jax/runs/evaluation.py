"""Evaluate a policy on many LHS episodes: one jitted call per chunk, with confidence intervals.

``evaluate(policy, scenarios, seed)`` rolls every episode to its end, in chunks that bound
memory (each chunk a queue of episodes through a pool of parallel slots, see
``rollout.make_pool_rollout_fn``), and returns per-episode results and a summary: success rate
with a Wilson 95 % interval, collision and timeout rates, bucket path length (mean and SD over
successful episodes, and over all), decisions. With a ``checkpoint`` folder the finished chunks
are kept, so a killed evaluation resumes.

With more than one JAX device each chunk is split over a one-axis ``jax.sharding.Mesh``
(``"episodes"``), one independent pool per device; the same code runs on GPUs, TPUs and, after
``jax.distributed.initialize()``, on many hosts. On a CPU, several host devices put N cores to work
(``jax.config.update("jax_num_cpu_devices", N)`` right after ``import jax``; the command line sets
one per core).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import time
from typing import Any, NamedTuple

import jax
import numpy as np

from excavator_jax.agents.policy import Policy, num_contexts
from excavator_jax.core import fileio, processes
from excavator_jax.core.keys import episode_keys, take_keys
from excavator_jax.core.stats import wilson_interval
from excavator_jax.runs import chunks
from excavator_jax.runs.pool import SLOTS, Trajectory
from excavator_jax.runs.rollout import ChunkRunner
from excavator_jax.sim import collision
from excavator_jax.sim.env import Env, default_env
from excavator_jax.sim.scenarios import Scenarios, validate_scenarios

#: Digits kept for continuous per-episode figures in the outputs (sub-millimetre), so that
#: reports do not depend on float rounding that differs between batch sizes.
DIGITS = 4


class EpisodeResults(NamedTuple):
    """Per-episode outcomes, each ``(n,)``.

    Attributes:
      success, collided, timed_out: bool outcomes (exactly one is true).
      collided_with: ``(n, len(COLLIDERS))`` bool over ``collision.COLLIDERS``.
      decisions: int32 decisions taken.
      path_length: metres the bucket travelled.
      min_clearance: metres, smallest clearance of the arm from the rock and the rover.
      tipping_margin: metres, on the hydraulic machine the episode's smallest tipping margin
        (``motion.tipping_margin``; negative: it would have tipped); NaN on the servo machine,
        and None where read from an evaluation written before the field existed.
    """

    success: np.ndarray
    collided: np.ndarray
    timed_out: np.ndarray
    collided_with: np.ndarray
    decisions: np.ndarray
    path_length: np.ndarray
    min_clearance: np.ndarray
    tipping_margin: np.ndarray | None = None


#: Episodes per jitted call of ``evaluate`` (and per resumable chunk of the CLI). Every call ends
#: in a tail of slots with nothing left to run, so a large set runs in few calls, with the same
#: results whatever the chunk size (``experiments/bench_irl_lhs.py`` measures large sets).
CHUNK_SIZE = 4096


def _results(out) -> EpisodeResults:
    return EpisodeResults(
        success=out.success,
        collided=out.collided,
        timed_out=out.timed_out,
        collided_with=out.collided_with,
        decisions=out.t,
        path_length=out.path_length,
        min_clearance=out.min_clearance,
        tipping_margin=out.tipping_margin,
    )


def _scenario_digest(scenarios: Scenarios) -> str:
    digest = hashlib.sha256()
    for name, value in sorted(dataclasses.asdict(scenarios).items()):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    return digest.hexdigest()


def _tree_digest(*trees) -> str:
    """SHA-256 of every array leaf (a policy's weights and contexts), for resume stamps."""
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(trees):
        digest.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return digest.hexdigest()


def _mask_stamp(env: Env, mask) -> str | list:
    """The mask variant of a run as it goes into stamps and summaries: a name, or a digest."""
    if mask is None:
        return env.config.mask
    if isinstance(mask, str):
        return mask
    return hashlib.sha256(np.ascontiguousarray(np.asarray(mask)).tobytes()).hexdigest()


def rollout_episodes(
    policy: Policy,
    scenarios: Scenarios,
    seed: int,
    *,
    env: Env | None = None,
    chunk_size: int = CHUNK_SIZE,
    slots: int = SLOTS,
    progress: bool = True,
    trajectories: bool | int = False,
    checkpoint: str | None = None,
    stamp: dict | None = None,
    keys=None,
    mask=None,
    queue: int | None = None,
):
    """Roll every scenario out to the end and collect per-episode outcomes.

    Args:
      policy, scenarios, seed: what to run; episode ``i``'s randomness comes from ``seed`` and
        ``i`` alone.
      env: the environment (the default one if None).
      chunk_size: episodes per jitted call; ``slots``: parallel episodes within it (see
        ``rollout.ChunkRunner``).
      progress: a progress bar over chunks.
      trajectories: also return the recorded ``Trajectory`` of every episode (``True``), or of
        the first ``K`` episodes only (an int ``K``: the chunks after them keep none).
      checkpoint: a folder for finished chunks: a rerun with the same arguments (and ``stamp``)
        skips them, so a killed evaluation resumes. The caller removes it when done.
      stamp: JSON-able facts that identify the run beyond what this function sees (e.g. the
        policy's file), compared on resume.
      keys: ``(n,)`` episode keys instead of those of ``seed`` (``rollout.ChunkRunner``).
      mask: the action-mask variant (a name of ``env.MASKS``, or one per episode); the
        environment's ``EnvConfig.mask`` when None.
      queue: chunks of ``queue`` episodes, a smaller set padded (``rollout.ChunkRunner``): runs
        of different sizes on one compiled program.

    Returns:
      ``EpisodeResults``, or ``(EpisodeResults, Trajectory)`` with ``trajectories``.
    """
    env = env or default_env()
    scenarios = validate_scenarios(scenarios)
    runner = ChunkRunner(
        env, policy, scenarios, seed, chunk_size, slots=slots, keys=keys, masks=mask, queue=queue
    )
    store = None
    if checkpoint is not None and processes.current().main:  # process 0 keeps the chunks
        run = {
            "policy": policy.name,
            "decoding": policy.decoding,
            "policy_data": _tree_digest(policy.weights, policy.contexts),
            "mask": _mask_stamp(env, mask),
            "seed": int(seed),
            "episodes": runner.n,
            "chunk_size": runner.size,
            "scenarios": _scenario_digest(scenarios),
            "trajectories": int(trajectories) if type(trajectories) is int else bool(trajectories),
            **(stamp or {}),
        }
        store = chunks.Checkpoint(checkpoint, run, EpisodeResults)
    kept = runner.n if trajectories is True else int(trajectories)

    def run(start):
        out, traj = runner(start)
        return _results(out), traj if start < kept else None

    done = chunks.run_chunks(runner.starts, run, store, EpisodeResults, progress)
    parts = [done[start][0] for start in runner.starts]
    trajs = [done[start][1] for start in runner.starts if done[start][1] is not None]
    results = EpisodeResults(*(np.concatenate(xs) for xs in zip(*parts)))
    if trajectories is False:
        return results
    if not trajs:
        return results, None
    traj = Trajectory(*(np.concatenate(xs)[:kept] for xs in zip(*trajs)))
    return results, traj


def summarize(
    results: EpisodeResults,
    policy_name: str,
    timing: dict | None = None,
    decoding: str | None = None,
    mask: str | None = None,
) -> dict:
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
        "decoding": decoding,
        "mask": mask,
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
        **_tipping_summary(results, rnd),
        "timing_s": dict(timing or {}),
    }


def _tipping(results: EpisodeResults) -> np.ndarray | None:
    """The episodes' tipping margins, where the machine has them (the hydraulic one)."""
    margin = results.tipping_margin
    if margin is None or np.all(np.isnan(margin)):
        return None
    return np.asarray(margin)


def _tipping_summary(results: EpisodeResults, rnd) -> dict:
    """``{"tipping_margin_m": {"min", "median", "tipped"}}`` on the hydraulic machine (each
    episode's smallest margin; ``tipped``: episodes whose margin went below 0), else nothing."""
    margin = _tipping(results)
    if margin is None:
        return {}
    return {
        "tipping_margin_m": {
            "min": rnd(np.min(margin)),
            "median": rnd(np.median(margin)),
            "tipped": int(np.sum(margin < 0)),
        }
    }


def evaluate(
    policy: Policy,
    scenarios: Scenarios,
    seed: int,
    *,
    env: Env | None = None,
    chunk_size: int = CHUNK_SIZE,
    slots: int = SLOTS,
    progress: bool = True,
    checkpoint: str | None = None,
    stamp: dict | None = None,
    mask=None,
) -> tuple[dict, EpisodeResults]:
    """Evaluate ``policy`` on ``scenarios``; returns ``(summary, per-episode results)``.

    The same policy, scenarios and seed give identical per-episode outcomes whatever the chunk
    size, the slots and the devices (each episode's randomness comes from its own key). See
    ``rollout_episodes`` for the arguments.
    """
    start = time.perf_counter()
    results = rollout_episodes(
        policy,
        scenarios,
        seed,
        env=env,
        chunk_size=chunk_size,
        slots=slots,
        progress=progress,
        checkpoint=checkpoint,
        stamp=stamp,
        mask=mask,
    )
    timing = {"total": time.perf_counter() - start}
    env = env or default_env()
    summary = summarize(results, policy.name, timing, policy.decoding, _mask_stamp(env, mask))
    return summary, results


def draws_summary(success: np.ndarray, draw: np.ndarray, n_draws: int) -> dict:
    """``{"n", "success_rate": {"mean", "sd", "q05", "q95"}}``: the spread over posterior draws
    of each draw's success rate (over the scenarios it ran on)."""
    rates = np.array([success[draw == d].mean() for d in range(n_draws)])
    rnd = lambda x: round(float(x), DIGITS)
    return {
        "n": int(n_draws),
        "success_rate": {
            "mean": rnd(rates.mean()),
            "sd": rnd(rates.std(ddof=1) if n_draws > 1 else 0.0),
            "q05": rnd(np.quantile(rates, 0.05)),
            "q95": rnd(np.quantile(rates, 0.95)),
        },
    }


def evaluate_contexts(
    policy: Policy,
    scenarios: Scenarios,
    seed: int,
    *,
    env: Env | None = None,
    chunk_size: int = CHUNK_SIZE,
    slots: int = SLOTS,
    progress: bool = True,
    checkpoint: str | None = None,
    stamp: dict | None = None,
    mask=None,
) -> tuple[dict, EpisodeResults, np.ndarray]:
    """Every one of a policy's ``S`` contexts on every scenario, in one program: the
    posterior-predictive evaluation of an agent that carries ``S`` posterior draws of θ.

    Run ``j`` plays scenario ``j // S`` with context ``j % S``, so one compiled rollout runs all
    ``n × S`` episodes. Every context meets scenario ``i`` with the same key (common random
    numbers), the key a plain :func:`evaluate` with ``seed`` gives episode ``i``: with one
    context the results equal ``evaluate``'s.

    Args:
      policy: an agent with ``S`` contexts (``Policy.contexts``), e.g. the IRL agent of a fit's
        draws (``artefacts.irl_agent(artefacts.load_fit(path, draws=S), env)``).
      scenarios: ``(n,)`` scenarios.
      seed: seed of the episodes' keys.
      env, chunk_size, slots, progress, checkpoint, stamp, mask: as for :func:`rollout_episodes`
        (a per-episode ``mask`` is given per scenario).

    Returns:
      ``(summary, results, draw)``: the summary over all ``n × S`` runs with ``"draws"``
      (:func:`draws_summary`), per-run results ordered scenario-major, and each run's context
      index.
    """
    start = time.perf_counter()
    env = env or default_env()
    scenarios = validate_scenarios(scenarios)
    n_draws = num_contexts(policy) or 1
    n = len(scenarios)
    scenario_of = np.repeat(np.arange(n), n_draws)
    results = rollout_episodes(
        policy,
        scenarios[scenario_of],
        seed,
        env=env,
        chunk_size=chunk_size,
        slots=slots,
        progress=progress,
        checkpoint=checkpoint,
        stamp=dict(stamp or {}, draws=n_draws),
        keys=take_keys(episode_keys(seed, n), scenario_of),
        mask=mask if mask is None or isinstance(mask, str) else np.asarray(mask)[scenario_of],
    )
    draw = np.tile(np.arange(n_draws), n)
    timing = {"total": time.perf_counter() - start}
    summary = summarize(results, policy.name, timing, policy.decoding, _mask_stamp(env, mask))
    summary["draws"] = draws_summary(results.success, draw, n_draws)
    return summary, results, draw


def episodes_csv(results: EpisodeResults, draw: np.ndarray | None = None) -> str:
    """The per-episode table as CSV text; with ``draw`` (posterior-predictive runs, ordered
    scenario-major) ``episode`` is the scenario's index and a ``draw`` column follows it."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    names = [f"collided_{c}" for c in collision.COLLIDERS]
    n_draws = 1 if draw is None else int(np.max(draw)) + 1
    tipping = _tipping(results)  # a column on the hydraulic machine only
    writer.writerow(
        [
            "episode",
            *(["draw"] if draw is not None else []),
            "success",
            "collided",
            "timed_out",
            *names,
            "decisions",
            "path_length_m",
            "min_clearance_m",
            *(["tipping_margin_m"] if tipping is not None else []),
        ]
    )
    for i in range(results.success.size):
        writer.writerow(
            [
                i // n_draws,
                *([int(draw[i])] if draw is not None else []),
                int(results.success[i]),
                int(results.collided[i]),
                int(results.timed_out[i]),
                *(int(v) for v in results.collided_with[i]),
                int(results.decisions[i]),
                f"{results.path_length[i]:.{DIGITS}f}",
                f"{results.min_clearance[i]:.{DIGITS}f}",
                *([f"{tipping[i]:.{DIGITS}f}"] if tipping is not None else []),
            ]
        )
    return out.getvalue()


def write_evaluation(
    path: str, summary: dict, results: EpisodeResults, draw: np.ndarray | None = None
) -> str:
    """Write the summary JSON to ``path`` and the per-episode CSV beside it; returns the CSV path."""
    csv_path = path[: -len(".json")] + "_episodes.csv" if path.endswith(".json") else path + ".csv"
    with fileio.atomic_open(csv_path, "w") as f:
        f.write(episodes_csv(results, draw))
    fileio.write_json(path, summary)
    return csv_path


__all__: list[Any] = [
    "CHUNK_SIZE",
    "DIGITS",
    "EpisodeResults",
    "draws_summary",
    "episodes_csv",
    "evaluate",
    "evaluate_contexts",
    "rollout_episodes",
    "summarize",
    "wilson_interval",
    "write_evaluation",
]
