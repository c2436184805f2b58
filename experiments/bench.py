"""Benchmarks against native peers: ``excavator-jax bench [--out B.json] [--quick] [--seed N]``.

Each comparison runs both sides in this one process, warms both up (compilation, first calls),
then times ``repeats`` pairs of runs, the two sides in turn (so that a burst of load on a shared
machine falls on both), and reports each side's median; ``pair_ratios`` lists each pair's
ratio beside the ratio of the medians:

* ``eval_irl``: the IRL agent (greedy ``argmax Q``, lookahead horizon 8, θ of the README's
  reproduce fit) on the same LHS episodes, by ``excavator_jax.runs.evaluation.evaluate`` and by the
  NumPy + ``mujoco.batch`` peer of ``excavator_jax.studies.bench.native`` on all cores; seconds
  and success rates of both; ``ratio`` = native seconds / JAX seconds (the library's speed-up);
* ``nuts``: BlackJAX NUTS (the library's sampler: ``inference.build_sampler`` / ``run_sampler``)
  against NumPyro's NUTS kernel on the synthetic log density of ``experiments/bench_nuts``
  (``eta`` fixed), and ``nuts_fit`` the same on the real fit's log density (the reproduce
  protocol's 40 expert demonstrations, ``eta`` sampled); the same starts (prior draws), chains,
  warm-up and draws, both compiled ahead of time and their chains run by ``lax.map``; effective
  samples per second = the smallest bulk ESS over the coordinates / seconds of warm-up +
  sampling, beside each side's largest R-hat; ``ratio`` = BlackJAX / NumPyro. NumPyro runs with
  its defaults plus a dense mass matrix and the same coordinates (``nuts.NUMPYRO_SETTINGS``);
* ``env``: batched decisions per second of a uniformly random allowed action, one decision from
  the reset states of the same episodes, ``jit(vmap(env.step))`` vs the peer's ``step``;
  ``ratio`` = JAX / native;
* ``scaling``: wall time of ``eval_irl`` on both sides against the number of episodes and against
  the lookahead horizon, plotted to ``<out>_scaling.png``. Every comparison of the IRL agent
  draws its ``n`` episodes with the same seed, and a point is measured once: the curve's
  ``episodes`` point is ``eval_irl``'s measurement, and the horizon curve's horizon-8 point the
  episode curve's ``horizon_episodes`` point (``make_measure``).

``machine`` records the cores, the platform, the package versions, the load average at start and
end, and the settings of the run. ``--only NAME[,NAME]`` runs some of the comparisons
(:data:`COMPARISONS`; ``nuts`` writes both ``nuts`` and ``nuts_fit``); ``B.json`` then holds
those and ``machine``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib.metadata
import importlib.util
import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

from excavator_jax.agents.modular import irl_policy
from excavator_jax.core import fileio
from excavator_jax.irl.features import LookaheadConfig
from excavator_jax.irl.likelihood import DESIGN_BUCKET
from excavator_jax.runs import evaluation
from excavator_jax.runs.rollout import MIN_SLOTS, SLOTS, ChunkRunner
from excavator_jax.sim.env import Env, default_env
from excavator_jax.sim.scenarios import sample_scenarios
from excavator_jax.studies.bench import env_steps, native, nuts

#: θ of the README's ``excavator-jax reproduce`` fit (posterior means, η sampled).
THETA = {"r": [0.20, 0.80], "gamma": [0.79, 0.964], "eta": 0.017}

#: The comparisons, in the order they run (``--only`` names them).
COMPARISONS = ("eval_irl", "nuts", "env", "scaling")

#: Packages whose versions ``machine`` records.
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "blackjax", "numpyro", "numpy")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Sizes of the comparisons.

    Attributes:
      episodes: LHS episodes of ``eval_irl``.
      repeats: timed runs per measurement (the median is reported), after a warm-up.
      seed: seed of the scenarios and of the samplers.
      chunk_size: the JAX side's episodes per jitted call (``evaluate``'s default).
      slots: the JAX side's episodes stepped in parallel within a call (``evaluate``'s default).
      env_episodes: episodes stepped together in ``env``.
      nuts: dataset and sampler sizes of ``nuts`` and ``nuts_fit`` (``experiments/bench_nuts``).
      scaling_episodes: episode counts of the scaling curve.
      scaling_horizons: lookahead horizons (decisions) of the scaling curve.
      horizon_episodes: episodes per point of the horizon curve.
    """

    episodes: int = 1000
    repeats: int = 3
    seed: int = 0
    chunk_size: int = evaluation.CHUNK_SIZE
    slots: int = SLOTS
    env_episodes: int = 1024
    nuts: nuts.NutsConfig = nuts.NutsConfig()
    scaling_episodes: tuple[int, ...] = (100, 300, 1000, 3000, 10000)
    scaling_horizons: tuple[int, ...] = (2, 4, 8, 16)
    horizon_episodes: int = 300


def quick_config(seed: int = 0) -> BenchConfig:
    """Tiny sizes, every stage and output (for the tests): one compiled chunk shape throughout,
    the smallest ``evaluate`` gives (a queue of ``MIN_SLOTS``), which is the program of every
    small IRL evaluation (``excavator-jax evaluate`` of a few episodes, the quick study's); the
    NUTS designs padded to the fits' bucket, so the samplers are those of small fits."""
    return BenchConfig(
        episodes=8,
        repeats=3,
        seed=seed,
        chunk_size=MIN_SLOTS,
        slots=MIN_SLOTS,
        env_episodes=8,
        nuts=nuts.NutsConfig(
            episodes=4,
            steps=10,
            chains=2,
            warmup=30,
            samples=40,
            expert_episodes=2,
            styles=2,
            bucket=DESIGN_BUCKET,
        ),
        scaling_episodes=(8, 16),
        scaling_horizons=(8,),
        horizon_episodes=8,
    )


def _paired_times(jax_fn, native_fn, repeats: int) -> dict:
    """Both sides timed in turn, ``repeats`` pairs (JAX, then native): a burst of load on a
    shared machine falls on both sides rather than on one. ``jax_fn()`` and ``native_fn()``
    return ``(seconds, result)``. Returns the medians, the last results, and each pair's
    native / JAX ratio (``pair_ratios``)."""
    jax_runs, native_runs = [], []
    for _ in range(repeats):
        jax_runs.append(jax_fn())
        native_runs.append(native_fn())
    jax_s, native_s = ([t for t, _ in runs] for runs in (jax_runs, native_runs))
    return {
        "jax_s": statistics.median(jax_s),
        "native_s": statistics.median(native_s),
        "jax_result": jax_runs[-1][1],
        "native_result": native_runs[-1][1],
        "pair_ratios": [round(n / j, 3) for n, j in zip(native_s, jax_s)],
    }


def _timed(fn):
    """``fn`` returning ``(seconds, result)`` of one call."""

    def run():
        t0 = time.perf_counter()
        out = fn()
        return time.perf_counter() - t0, out

    return run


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
    """``measure(n, horizon=8)``: both sides' paired timings (``_paired_times``) of the greedy IRL
    agent with that lookahead horizon on the ``n`` LHS episodes of ``config.seed``.

    Each ``(n, horizon)`` is measured once and remembered: ``eval_irl``, the scaling curve's
    episode points (horizon 8) and its horizon points share the points they have in common. Before
    the timed pairs, the JAX side runs untimed once where its chunk program (the horizon, the
    queue and the slots) has not run yet, on the first ``WARMUP_EPISODES`` episodes in that
    program's queue (the compilation and the program's first execution), and the native side
    once for each new horizon on those episodes (its first call). Neither warm-up runs the
    point's whole set; the timed runs do.
    """
    pairs, ran, warmed, done = {}, set(), set(), {}

    def measure(n: int, horizon: int = 8) -> dict:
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
        done[n, horizon] = _paired_times(
            _timed(lambda: pair.run_jax(scenarios)), _timed(run_native), config.repeats
        )
        return done[n, horizon]

    return measure


def bench_eval_irl(measure, config: BenchConfig) -> dict:
    t = measure(config.episodes)
    return {
        "jax_s": t["jax_s"],
        "native_s": t["native_s"],
        "ratio": t["native_s"] / t["jax_s"],
        "pair_ratios": t["pair_ratios"],
        "jax_success": t["jax_result"],
        "native_success": t["native_result"],
    }


def bench_env_pair(env: Env, config: BenchConfig) -> dict:
    n = config.env_episodes
    scenarios = sample_scenarios(n, config.seed + 1)
    states = jax.jit(jax.vmap(env.reset))(scenarios)
    run_jax, _ = env_steps.prepare_batched(env_steps.make_random_step(env), states, n)
    peer = native.make_native(env, scenarios, native.heightfields(env, scenarios))
    start = peer.reset()
    rng = np.random.default_rng(config.seed)

    def native_decision():
        return peer.step(start, peer.random_actions(start, rng))

    native_decision()  # warm-up
    t = _paired_times(lambda: (run_jax(), None), _timed(native_decision), config.repeats)
    jax_rate, native_rate = n / t["jax_s"], n / t["native_s"]
    return {
        "jax_steps_per_s": jax_rate,
        "native_steps_per_s": native_rate,
        "ratio": jax_rate / native_rate,
        "pair_ratios": t["pair_ratios"],
    }


def bench_scaling(measure, config: BenchConfig, progress=print) -> dict:
    """Seconds of both sides against episodes (horizon 8) and against the horizon (at
    ``horizon_episodes``); points ``measure`` has already taken are not taken again."""

    def curve(axis: str, points) -> dict:
        row = {axis: [], "jax_s": [], "native_s": [], "pair_ratios": []}
        for value, n, h in points:
            t = measure(n, h)
            row[axis].append(value)
            for key in ("jax_s", "native_s", "pair_ratios"):
                row[key].append(t[key])
            label = f"{n} episodes" if axis == "n" else f"horizon {h}"
            progress(f"  scaling: {label}, JAX {t['jax_s']:.2f} s, native {t['native_s']:.2f} s")
        return row

    episodes = curve("n", [(n, n, 8) for n in config.scaling_episodes])
    horizon = curve("h", [(h, config.horizon_episodes, h) for h in config.scaling_horizons])
    return {
        "episodes": {**episodes, "repeats": [config.repeats] * len(config.scaling_episodes)},
        "horizon": {**horizon, "episodes": config.horizon_episodes},
    }


def plot_scaling(scaling: dict, path: str) -> None:
    """Two panels: seconds against episodes (log-log) and against the horizon."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    ep, hz = scaling["episodes"], scaling["horizon"]
    for side, label in (("jax_s", "excavator_jax (JAX)"), ("native_s", "native MuJoCo + NumPy")):
        a.loglog(ep["n"], ep[side], "o-", label=label)
        b.plot(hz["h"], hz[side], "o-", label=label)
    a.set(xlabel="episodes", ylabel="wall time, s", title="IRL-agent evaluation, horizon 8")
    b.set(
        xlabel="lookahead horizon, decisions",
        ylabel="wall time, s",
        title=f"{hz['episodes']} episodes",
    )
    for ax in (a, b):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    with fileio.atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)
    plt.close(fig)


def machine_info(config: BenchConfig, quick: bool) -> dict:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    settings = dataclasses.asdict(config)
    settings.update(
        quick=quick,
        theta=THETA,
        decision_rule="greedy argmax Q over the allowed actions",
        eval_horizon=8,
        native_threads=native.cores(),
        numpyro=nuts.NUMPYRO_SETTINGS,
    )
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "cores": native.cores(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "jax_devices": [str(d) for d in jax.devices()],
        "packages": versions,
        "load_average_start": list(os.getloadavg()),
        "settings": settings,
    }


def scaling_png(out: str) -> str:
    root, _ = os.path.splitext(out)
    return root + "_scaling.png"


def run_bench(
    out: str,
    config: BenchConfig,
    *,
    quick: bool = False,
    only: tuple[str, ...] | None = None,
    progress=print,
) -> dict:
    """Run the comparisons (all, or ``only`` those of :data:`COMPARISONS`), write ``out`` (JSON)
    and, with ``scaling``, the scaling plot beside it."""
    only = COMPARISONS if only is None else tuple(only)
    unknown = [name for name in only if name not in COMPARISONS]
    if unknown:
        raise ValueError(f"bench: unknown comparison(s) {unknown}; choose from {COMPARISONS}")
    fileio.check_writable(out)
    start = time.perf_counter()
    say = progress
    progress = lambda text: say(f"[{time.perf_counter() - start:6.0f} s] {text}")
    if "nuts" in only and importlib.util.find_spec("numpyro") is None:
        nuts.require_numpyro()
    machine = machine_info(config, quick)
    machine["settings"]["only"] = list(only)
    env = default_env()
    record = {}
    measure = make_measure(env, config)
    if "eval_irl" in only:
        progress(f"eval_irl: {config.episodes} episodes")
        record["eval_irl"] = bench_eval_irl(measure, config)
        progress(f"  {record['eval_irl']}")
    if "nuts" in only:
        progress("nuts: the synthetic log density")
        record["nuts"] = nuts.synthetic_pair(config.nuts, progress)
        progress(f"nuts_fit: {config.nuts.expert_episodes} expert demonstrations, eta sampled")
        record["nuts_fit"] = nuts.fit_pair(config.nuts, env, progress)
    if "env" in only:
        progress(f"env: {config.env_episodes} episodes")
        record["env"] = bench_env_pair(env, config)
        progress(f"  {record['env']}")
    if "scaling" in only:
        progress("scaling")
        scaling = bench_scaling(measure, config, progress)
        png = scaling_png(out)
        plot_scaling(scaling, png)
        scaling["plot"] = os.path.basename(png)
        record["scaling"] = scaling
    machine["load_average_end"] = list(os.getloadavg())
    record["machine"] = machine
    fileio.write_json(out, record)
    return record


def headline(record: dict) -> str:
    """One line of a bench record's ratios, for the command line."""
    parts = []
    if "eval_irl" in record:
        e = record["eval_irl"]
        parts.append(
            f"eval_irl {e['ratio']:.2f}x (JAX {e['jax_s']:.2f} s, native {e['native_s']:.2f} s)"
        )
    for name in ("nuts", "nuts_fit"):
        if name in record:
            n = record[name]
            parts.append(
                f"{name} {n['ratio']:.2f}x (R-hat {n['blackjax_rhat_max']:.3f} / "
                f"{n['numpyro_rhat_max']:.3f})"
            )
    if "env" in record:
        parts.append(f"env {record['env']['ratio']:.2f}x")
    if "scaling" in record:
        parts.append(f"scaling plot {record['scaling']['plot']}")
    return ", ".join(parts) or "nothing run"


def config_for(quick: bool, seed: int, episodes: int | None = None) -> BenchConfig:
    """The default or the quick sizes, with the seed (and optionally the episodes) given."""
    config = quick_config(seed) if quick else BenchConfig(seed=seed)
    return config if episodes is None else dataclasses.replace(config, episodes=episodes)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="bench.json")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--only", default=None, help="NAME[,NAME] of " + ", ".join(COMPARISONS))
    args = parser.parse_args(argv)
    config = config_for(args.quick, args.seed, args.episodes)
    only = None if args.only is None else tuple(args.only.split(","))
    return run_bench(args.out, config, quick=args.quick, only=only)


if __name__ == "__main__":
    main()
