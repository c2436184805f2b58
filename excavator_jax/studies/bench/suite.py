"""The bench's runner: ``excavator-jax bench [--out B.json] [--quick] [--only NAME[,NAME]]``.

Each comparison runs both sides in this one process, warms both up (compilation, first calls),
then times ``repeats`` pairs of runs, the two sides in turn (so that a burst of load on a shared
machine falls on both), and reports each side's median; ``pair_ratios`` lists each pair's
ratio beside the ratio of the medians:

* ``eval_irl`` (:mod:`eval_irl`): the IRL agent (greedy ``argmax Q``, lookahead horizon 8, θ of
  the README's reproduce fit) on the same LHS episodes, by ``excavator_jax.runs.evaluation``'s
  ``evaluate`` and by the NumPy + ``mujoco.batch`` peer (:mod:`native`) on all cores; seconds
  and success rates of both; ``ratio`` = native seconds / JAX seconds (the library's speed-up);
* ``nuts`` (:mod:`nuts`): BlackJAX NUTS (the library's sampler: ``inference.build_sampler`` /
  ``run_sampler``) against NumPyro's NUTS kernel on a synthetic log density (``eta`` fixed),
  and ``nuts_fit`` the same on the real fit's log density (the reproduce protocol's 40 expert
  demonstrations, ``eta`` sampled); the same starts (prior draws), chains, warm-up and draws,
  both compiled ahead of time and their chains run by ``lax.map``; effective samples per second
  = the smallest bulk ESS over the coordinates / seconds of warm-up + sampling, beside each
  side's largest R-hat; ``ratio`` = BlackJAX / NumPyro. NumPyro runs with its defaults plus a
  dense mass matrix and the same coordinates (``nuts.NUMPYRO_SETTINGS``);
* ``env`` (:mod:`env_steps`): batched decisions per second of a uniformly random allowed
  action, one decision from the reset states of the same episodes, ``jit(vmap(env.step))`` vs
  the peer's ``step``; ``ratio`` = JAX / native;
* ``scaling`` (:mod:`scaling`): wall time of ``eval_irl`` on both sides against the number of
  episodes and against the lookahead horizon, plotted to ``<out>_scaling.png``. Every
  comparison of the IRL agent draws its ``n`` episodes with the same seed, and a point is
  measured once: the curve's ``episodes`` point is ``eval_irl``'s measurement, and the horizon
  curve's horizon-8 point the episode curve's ``horizon_episodes`` point
  (``eval_irl.make_measure``).

``machine`` records the cores, the platform, the package versions, the load average at start and
end, and the settings of the run. ``--only NAME[,NAME]`` runs some of the comparisons
(:data:`COMPARISONS`; ``nuts`` writes both ``nuts`` and ``nuts_fit``); ``B.json`` then holds
those and ``machine``. Only ``nuts`` needs NumPyro (``pip install "excavator_jax[bench]"``);
without it, asking for ``nuts`` is an ``InputError`` before anything runs.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import os
import platform
import time

import jax

from excavator_jax.core import fileio, names
from excavator_jax.core.errors import InputError
from excavator_jax.sim.env import default_env
from excavator_jax.studies.bench import env_steps, eval_irl, native, nuts
from excavator_jax.studies.bench.config import EVAL_HORIZON, THETA, BenchConfig
from excavator_jax.studies.bench.scaling import plot_scaling, scaling_curves, scaling_png

#: The comparisons, in the order they run (``--only`` names them).
COMPARISONS = names.BENCH_COMPARISONS

#: Packages whose versions ``machine`` records.
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "blackjax", "numpyro", "numpy")


def machine_info(config: BenchConfig, quick: bool) -> dict:
    """What ran where: the date, the cores, the platform, the package versions (None: not
    installed), the JAX devices, the load average at start and the run's settings."""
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
        eval_horizon=EVAL_HORIZON,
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


def run_bench(
    out: str,
    config: BenchConfig,
    *,
    quick: bool = False,
    only: tuple[str, ...] | None = None,
    progress=print,
) -> dict:
    """Run the comparisons (all, or ``only`` those of :data:`COMPARISONS`), write ``out`` (JSON)
    and, with ``scaling``, the scaling plot beside it.

    Args:
      out: the ``.json`` record to write; its folder must exist.
      config: the sizes (:func:`config.config_for`).
      quick: recorded in ``machine.settings`` (the quick sizes are ``config``'s).
      only: names of :data:`COMPARISONS` to run (default: all); ``nuts`` writes both ``nuts``
        and ``nuts_fit`` and needs NumPyro.
      progress: called with one line of text per stage.

    Returns:
      The record written: one entry per comparison run, then ``machine``.

    Raises:
      InputError: an unknown comparison, an unwritable ``out``, or ``nuts`` without NumPyro.
    """
    only = COMPARISONS if only is None else tuple(only)
    unknown = [name for name in only if name not in COMPARISONS]
    if unknown:
        raise InputError(f"bench: unknown comparison(s) {unknown}; choose from {COMPARISONS}")
    fileio.check_writable(out)
    start = time.perf_counter()
    say = progress
    progress = lambda text: say(f"[{time.perf_counter() - start:6.0f} s] {text}")
    if "nuts" in only:
        nuts.require_numpyro()
    machine = machine_info(config, quick)
    machine["settings"]["only"] = list(only)
    env = default_env()
    record = {}
    measure = eval_irl.make_measure(env, config)
    if "eval_irl" in only:
        progress(f"eval_irl: {config.episodes} episodes")
        record["eval_irl"] = eval_irl.eval_irl_pair(measure, config)
        progress(f"  {record['eval_irl']}")
    if "nuts" in only:
        progress("nuts: the synthetic log density")
        record["nuts"] = nuts.synthetic_pair(config.nuts, progress)
        progress(f"nuts_fit: {config.nuts.expert_episodes} expert demonstrations, eta sampled")
        record["nuts_fit"] = nuts.fit_pair(config.nuts, env, progress)
    if "env" in only:
        progress(f"env: {config.env_episodes} episodes")
        record["env"] = env_steps.env_pair(env, config)
        progress(f"  {record['env']}")
    if "scaling" in only:
        progress("scaling")
        scaling = scaling_curves(measure, config, progress)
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
