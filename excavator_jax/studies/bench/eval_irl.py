"""The bench's ``eval_irl`` comparison: the IRL agent's evaluation, the library against the
native peer, on the same LHS episodes.

The JAX side is ``excavator_jax.runs.evaluation.evaluate``; the native side the NumPy +
``mujoco.batch`` peer of :mod:`native` on all cores; both run the agent of :mod:`config`. A point
``(episodes, horizon)`` is measured once by :func:`make_measure` and shared with the scaling
curves (``scaling``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from excavator_jax.agents.modular import irl_policy
from excavator_jax.irl.features import LookaheadConfig
from excavator_jax.runs import evaluation
from excavator_jax.runs.rollout import ChunkRunner
from excavator_jax.sim.env import Env
from excavator_jax.sim.scenarios import sample_scenarios
from excavator_jax.studies.bench import native, timing
from excavator_jax.studies.bench.config import EVAL_HORIZON, THETA, BenchConfig

#: Episodes of each side's untimed first run: the JAX side's for each new chunk program (in that
#: program's queue), the native side's for each new horizon.
WARMUP_EPISODES = 64


class EvalPair(NamedTuple):
    """The greedy IRL agent of one lookahead horizon on both sides.

    ``run_jax(scenarios)`` evaluates every episode to its end with ``evaluate`` and returns the
    success rate; ``prepare_native(scenarios)`` builds the peer for the scenarios (untimed) and
    returns the timed ``run() -> success rate``; ``runner(scenarios, queue=None)`` is the
    ``ChunkRunner`` that ``evaluate`` runs them with (its program: the queue and the slots), or
    with ``queue`` the scenarios in a queue of that size.
    """

    run_jax: Callable
    prepare_native: Callable
    runner: Callable


def _make_eval_pair(env: Env, config: BenchConfig, horizon: int) -> EvalPair:
    lookahead = LookaheadConfig(horizon=horizon)
    policy = irl_policy(env, THETA, greedy=True, lookahead_config=lookahead)

    def run_jax(scenarios) -> float:
        summary, _ = evaluation.evaluate(
            policy,
            scenarios,
            config.seed,
            env=env,
            chunk_size=config.chunk_size,
            slots=config.slots,
            progress=False,
        )
        return summary["success_rate"]

    def prepare_native(scenarios):
        peer = native.make_native(
            env, scenarios, native.heightfields(env, scenarios), lookahead=lookahead
        )
        return lambda: float(peer.evaluate(THETA).success.mean())

    def runner(scenarios, queue: int | None = None) -> ChunkRunner:
        return ChunkRunner(
            env, policy, scenarios, config.seed, config.chunk_size, slots=config.slots, queue=queue
        )

    return EvalPair(run_jax, prepare_native, runner)


def make_measure(env: Env, config: BenchConfig):
    """``measure(n, horizon=EVAL_HORIZON)``: both sides' paired timings (``timing.paired_times``)
    of the greedy IRL agent with that lookahead horizon on the ``n`` LHS episodes of
    ``config.seed``.

    Each ``(n, horizon)`` is measured once and remembered: ``eval_irl``, the scaling curve's
    episode points (horizon 8) and its horizon points share the points they have in common. Before
    the timed pairs, the JAX side runs untimed once where its chunk program (the horizon, the
    queue and the slots) has not run yet, on the first ``WARMUP_EPISODES`` episodes in that
    program's queue (the compilation and the program's first execution), and the native side
    once for each new horizon on those episodes (its first call). Neither warm-up runs the
    point's whole set; the timed runs do.
    """
    pairs, ran, warmed, done = {}, set(), set(), {}

    def measure(n: int, horizon: int = EVAL_HORIZON) -> dict:
        if (n, horizon) in done:
            return done[n, horizon]
        if horizon not in pairs:
            pairs[horizon] = _make_eval_pair(env, config, horizon)
        pair = pairs[horizon]
        scenarios = sample_scenarios(n, config.seed)
        first = scenarios[: min(n, WARMUP_EPISODES)]
        runner = pair.runner(scenarios)
        program = (horizon, runner.size, runner.slots)
        if program not in ran:
            warm = pair.runner(first, queue=runner.size)
            assert (warm.size, warm.slots) == (runner.size, runner.slots), "not the same program"
            warm(0)
            ran.add(program)
        if horizon not in warmed:
            pair.prepare_native(first)()
            warmed.add(horizon)
        run_native = pair.prepare_native(scenarios)
        done[n, horizon] = timing.paired_times(
            timing.timed(lambda: pair.run_jax(scenarios)), timing.timed(run_native), config.repeats
        )
        return done[n, horizon]

    return measure


def eval_irl_pair(measure, config: BenchConfig) -> dict:
    t = measure(config.episodes)
    return {
        "jax_s": t["jax_s"],
        "native_s": t["native_s"],
        "ratio": t["native_s"] / t["jax_s"],
        "pair_ratios": t["pair_ratios"],
        "jax_success": t["jax_result"],
        "native_success": t["native_result"],
    }
