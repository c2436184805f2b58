"""Simulation-based calibration (SBC) of the fit, after Talts, Betancourt, Simpson, Vehtari and
Gelman (2018), "Validating Bayesian inference algorithms with simulation-based calibration".

For ``n`` parameter sets θ drawn from the simulation prior (:data:`SIMULATION_PRIOR`), the IRL
agent with that θ demonstrates ``episodes`` LHS scenarios in the environment (sampling its
actions from ``softmax(Q / eta)``, the likelihood's own model); the lookahead features of the
demonstrations are computed, and NUTS fits θ back under the same prior. If the whole chain —
features, likelihood, coordinates, sampler — is right, the rank of each true parameter among
``draws`` thinned posterior draws is uniform on ``0..draws``, and the 90 % intervals cover the
truth 90 % of the time.

Everything runs as a few compiled programs: one rollout for all ``n x episodes`` episodes (θ is
the agent's traced context: episode ``i`` acts with θ ``i % n`` on scenario ``i // n``), one
feature computation for all of them, and one compiled sampler for every fit (each design padded
to the largest number of timesteps with steps that contribute exactly 0, ``likelihood.pad_design``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import Any, NamedTuple

import jax
import numpy as np
from scipy import stats

from excavator_jax.agents.modular import irl_policy
from excavator_jax.core import fileio, processes
from excavator_jax.core.errors import InputError
from excavator_jax.core.keys import split_seed
from excavator_jax.irl import inference
from excavator_jax.irl.dataset import FeatureDataset
from excavator_jax.irl.features import LookaheadConfig, features_of_demos
from excavator_jax.irl.likelihood import design_tensor, pad_design
from excavator_jax.irl.modules import Module, default_modules
from excavator_jax.runs.demos import collect_demos
from excavator_jax.sim.env import Env, default_env
from excavator_jax.sim.scenarios import sample_scenarios

__all__ = [
    "SIMULATION_PRIOR",
    "CalibrateConfig",
    "calibrate",
    "parameter_names",
    "plot_ranks",
    "ranks_png",
    "run_calibration",
]

#: The simulation prior, which the fits of :func:`calibrate` use too (SBC needs the same prior on
#: both sides). It is meant to put θ where fits of demonstrations land, unlike the library's
#: weakly informative default (Beta(2, 2) discounts, mostly 0.2-0.8): ``r`` uniform on the simplex;
#: each discount ``gamma ~ Beta(6, 1.2)`` (median 0.88, 90 % in 0.61-0.985, 2 % above 0.99); and
#: ``eta ~ LogNormal(log 0.015, 0.5)`` (90 % in 0.0066-0.034; fits of the expert give about 0.012),
#: a demonstrator who mostly, not always, takes the best action.
SIMULATION_PRIOR = inference.Prior(
    alpha=1.0, gamma_a=6.0, gamma_b=1.2, eta_log_mean=math.log(0.015), eta_log_std=0.5
)


@dataclasses.dataclass(frozen=True)
class CalibrateConfig:
    """Sizes of a calibration run.

    Attributes:
      n: parameter sets drawn from the prior (one fit each).
      episodes: demonstration episodes per parameter set.
      seed: seed of θ, the scenarios, the episodes and the fits.
      draws: thinned posterior draws each truth is ranked among (ranks ``0..draws``).
      bins: histogram bins of the uniformity test (``draws + 1`` must divide by it).
      chains, warmup, samples: the NUTS fit of each parameter set.
      prior: the simulation prior, also the fits' prior.
      chunk_size: episodes per compiled rollout call.
      pad_to: designs are padded to a multiple of this many timesteps.
    """

    n: int = 100
    episodes: int = 20
    seed: int = 0
    draws: int = 99
    bins: int = 10
    chains: int = 4
    warmup: int = 200
    samples: int = 500
    prior: inference.Prior = SIMULATION_PRIOR
    chunk_size: int = 512
    pad_to: int = 256

    def __post_init__(self) -> None:
        for name in ("n", "episodes", "draws", "bins", "chains", "warmup", "samples"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise InputError(f"calibrate: {name} must be a positive integer, got {value!r}")
        if (self.draws + 1) % self.bins:
            raise InputError(
                f"calibrate: draws + 1 = {self.draws + 1} must divide into {self.bins} bins"
            )
        if self.draws > self.chains * self.samples:
            raise InputError(
                f"calibrate: {self.draws} draws are more than the {self.chains * self.samples} "
                "the fits keep"
            )


def parameter_names(num_modules: int) -> list[str]:
    """``["r[0]", ..., "gamma[0]", ..., "eta"]``: the scalar parameters that are ranked."""
    return (
        [f"r[{i}]" for i in range(num_modules)]
        + [f"gamma[{i}]" for i in range(num_modules)]
        + ["eta"]
    )


def _scalars(theta: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{"r[0]": (...), ...}`` of θ with leaves ``(..., N)`` and ``eta (...)``."""
    n = theta["r"].shape[-1]
    out = {f"r[{i}]": theta["r"][..., i] for i in range(n)}
    out.update({f"gamma[{i}]": theta["gamma"][..., i] for i in range(n)})
    out["eta"] = theta["eta"]
    return out


def _simulate(config: CalibrateConfig, env: Env, modules, thetas, progress: bool):
    """Demonstrations of every θ: ``(n x episodes)`` episodes, episode ``i`` by θ ``i % n``."""
    scenarios = sample_scenarios(config.episodes, config.seed)
    tiled = scenarios[np.arange(config.n * config.episodes) // config.n]
    policy = irl_policy(env, thetas, modules, decoding="sample")
    return collect_demos(
        policy,
        tiled,
        config.seed,
        env=env,
        chunk_size=config.chunk_size,
        progress=progress,
        meta={"policy": "irl (calibration)"},
    )


def _designs(config: CalibrateConfig, dataset: FeatureDataset, modules):
    """One design per θ, padded to one number of timesteps; and each one's true timesteps."""
    designs, timesteps = [], []
    for k in range(config.n):
        rows = np.arange(k, config.n * config.episodes, config.n)
        part = FeatureDataset(*(None if x is None else np.asarray(x)[rows] for x in dataset))
        designs.append(design_tensor(part, modules))
        timesteps.append(int(np.asarray(part.valid).sum()))
    size = -(-max(timesteps) // config.pad_to) * config.pad_to
    return [pad_design(d, size) for d in designs], timesteps


#: The diagnostics recorded of every fit.
DIAGNOSTICS = ("rhat_max", "ess_bulk_min", "divergences", "steps_per_draw")


class _Fits(NamedTuple):
    """What the fits of every θ recorded, in θ's order."""

    ranks: dict[str, list[int]]  # ``{PARAM: [rank of each truth among the thinned draws]}``
    covered: dict[str, list[bool]]  # ``{PARAM: [each truth inside its 90 % interval]}``
    diagnostics: dict[str, list[float]]  # ``{rhat_max | ess_bulk_min | ...: [each fit's]}``
    compile_s: float  # the sampler's compilation, seconds
    seconds: float  # the fits, seconds


def _fit_each(config: CalibrateConfig, modules, designs, timesteps, truth, key_fits, progress):
    """NUTS on each θ's design with one compiled sampler; each truth's rank and coverage.

    ``truth``: ``{PARAM: (n,)}`` the true parameters; ``timesteps`` each design's own (for the
    progress line). Returns a :class:`_Fits`.
    """
    names = parameter_names(len(modules))
    log_posterior = inference.log_posterior_fn(None, config.prior)
    keys = jax.random.split(key_fits, config.n)

    def starts(k):
        return inference.initial_positions(keys[k], config.prior, len(modules), config.chains)

    sampler = inference.build_sampler(
        log_posterior, starts(0), designs[0], warmup=config.warmup, samples=config.samples
    )

    def fit(k: int) -> dict:
        trace = inference.run_sampler(
            sampler, jax.random.fold_in(keys[k], 1), starts(k), designs[k]
        )
        result = inference.fit_result(trace, config.prior, sample_eta=True)
        draws = _scalars(inference.thin_draws(inference.fit_draws(result), config.draws))
        lower = _scalars({p: result.summary[p]["q05"] for p in ("r", "gamma", "eta")})
        upper = _scalars({p: result.summary[p]["q95"] for p in ("r", "gamma", "eta")})
        value = {name: float(truth[name][k]) for name in names}
        return {
            "ranks": {name: int(np.sum(draws[name] < value[name])) for name in names},
            "covered": {name: bool(lower[name] <= value[name] <= upper[name]) for name in names},
            "diagnostics": {stat: float(result.diagnostics[stat]) for stat in DIAGNOSTICS},
        }

    ranks = {name: [] for name in names}
    covered = {name: [] for name in names}
    fits = {stat: [] for stat in DIAGNOSTICS}
    t1 = time.perf_counter()
    # The fits are shared over the run's processes (``core.processes``), each fit whole.
    encode = lambda record: json.dumps(record).encode()
    shared = processes.current().share(range(config.n), fit, encode, json.loads, "calibrate/fits")
    for k, record in enumerate(shared):
        for name in names:
            ranks[name].append(record["ranks"][name])
            covered[name].append(record["covered"][name])
        for stat in fits:
            fits[stat].append(record["diagnostics"][stat])
        if progress:
            print(
                f"  calibrate: fit {k + 1}/{config.n}, {timesteps[k]} timesteps, R-hat "
                f"{record['diagnostics']['rhat_max']:.3f}",
                end="\r",
                flush=True,
            )
    t_fits = time.perf_counter() - t1
    if progress:
        print()
    return _Fits(ranks, covered, fits, sampler.compile_s, t_fits)


def _record(config: CalibrateConfig, thetas, demos, timesteps, fits: _Fits, timing) -> dict:
    """The ``C.json`` record (see :func:`calibrate`): the ranks' uniformity tests, the
    coverage, the settings and the fits' diagnostics."""
    counts = {
        name: np.bincount(np.asarray(r) * config.bins // (config.draws + 1), minlength=config.bins)
        for name, r in fits.ranks.items()
    }
    each = fits.diagnostics
    return {
        "n": config.n,
        "draws": config.draws,
        "ranks": fits.ranks,
        "uniformity_p": {name: float(stats.chisquare(c).pvalue) for name, c in counts.items()},
        "coverage90": {name: float(np.mean(c)) for name, c in fits.covered.items()},
        "timing_s": timing,
        "episodes": config.episodes,
        "seed": config.seed,
        "bins": config.bins,
        "test": f"chi-square of the ranks in {config.bins} equal bins",
        "prior": dataclasses.asdict(config.prior),
        "fit": {"chains": config.chains, "warmup": config.warmup, "samples": config.samples},
        "fits": {
            "rhat_max": max(each["rhat_max"]),
            "ess_bulk_min": min(each["ess_bulk_min"]),
            "divergences": int(sum(each["divergences"])),
            "steps_per_draw": float(np.mean(each["steps_per_draw"])),
            "timesteps_mean": float(np.mean(timesteps)),
            "demo_success": float(np.mean(demos.success)),
            "each": {**each, "timesteps": timesteps},
        },
        "thetas": {k: np.asarray(v).tolist() for k, v in thetas.items()},
        "load_average": list(os.getloadavg()),
        **processes.processes_record(),
    }


def run_calibration(
    config: CalibrateConfig = CalibrateConfig(),
    *,
    env: Env | None = None,
    modules: tuple[Module, ...] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Runs SBC and returns the ``C.json`` record (see :func:`calibrate`)."""
    env = env or default_env()
    modules = tuple(default_modules() if modules is None else modules)
    start = time.perf_counter()
    key_theta, key_fits = split_seed(config.seed)
    thetas = jax.tree.map(
        np.asarray, inference.sample_prior(key_theta, config.prior, len(modules), config.n)
    )

    demos = _simulate(config, env, modules, thetas, progress)
    t_simulate = time.perf_counter() - start
    t0 = time.perf_counter()
    # The agent's own lookahead (closed-form kinematics): the likelihood sees what it acted on.
    dataset = features_of_demos(demos, env, LookaheadConfig())
    designs, timesteps = _designs(config, dataset, modules)
    t_features = time.perf_counter() - t0

    truth = _scalars(thetas)
    fits = _fit_each(config, modules, designs, timesteps, truth, key_fits, progress)
    timing = {
        "simulate": t_simulate,
        "features": t_features,
        "compile": fits.compile_s,
        "fits": fits.seconds,
        "total": time.perf_counter() - start,
    }
    return _record(config, thetas, demos, timesteps, fits, timing)


def ranks_png(out: str) -> str:
    """``C_ranks.png`` beside ``C.json``."""
    root, _ = os.path.splitext(out)
    return root + "_ranks.png"


def plot_ranks(record: dict[str, Any], path: str) -> None:
    """Rank histograms, one panel per parameter, with the 99 % band of a uniform histogram."""
    from matplotlib.figure import Figure

    names = list(record["ranks"])
    bins, n, draws = record["bins"], record["n"], record["draws"]
    lo, hi = stats.binom.ppf([0.005, 0.995], n, 1 / bins)
    fig = Figure(figsize=(3 * len(names), 2.8))
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    edges = np.linspace(0, draws + 1, bins + 1)
    for ax, name in zip(axes, names, strict=True):
        ax.axhspan(lo, hi, color="0.85", label="99 % if uniform")
        ax.hist(record["ranks"][name], bins=edges, color="tab:blue", edgecolor="white")
        ax.axhline(n / bins, color="0.4", lw=0.8)
        ax.set_title(f"{name}: p = {record['uniformity_p'][name]:.2f}", fontsize="small")
        ax.set_xlabel(f"rank among {draws} draws")
    axes[0].set_ylabel("parameter sets")
    axes[0].legend(fontsize="x-small", loc="lower left")
    fig.tight_layout()
    fileio.save_figure(fig, path, dpi=110)


def calibrate(
    out: str, config: CalibrateConfig = CalibrateConfig(), *, progress: bool = True
) -> dict[str, Any]:
    """Runs SBC; writes ``out`` (``C.json``) and the rank histograms ``C_ranks.png`` beside it.

    ``C.json`` holds ``n``, ``draws``, ``ranks`` (``{PARAM: [rank of each truth]}``, ``PARAM``
    one of :func:`parameter_names`), ``uniformity_p`` (``{PARAM: p}`` of a chi-square test of the
    ranks in ``bins`` equal bins), ``coverage90`` (``{PARAM: fraction of truths inside the 90 %
    interval}``), ``timing_s`` (``simulate``, ``features``, ``compile``, ``fits``, ``total``), then
    the settings, the fits' diagnostics, the true θ, the load average, and ``processes`` and
    ``devices`` (the run's process count and all of their devices, ``core.processes``).
    """
    png = ranks_png(out)
    main = processes.current().main  # process 0 writes the outputs
    if main:
        fileio.check_writable(out)
        fileio.check_writable(png)
    record = run_calibration(config, progress=progress and main)
    if main:
        plot_ranks(record, png)
        fileio.write_json(out, record)
    return record
