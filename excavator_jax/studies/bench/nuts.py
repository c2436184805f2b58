"""The bench's ``nuts`` comparison: NUTS on the modular-IRL posterior, BlackJAX (the library's
sampler) and NumPyro.

Two log densities:

* the synthetic one: 40 episodes x 50 steps (about 2,000 valid timesteps) x 7 actions x 2 modules
  drawn from the modular policy itself, ``eta`` fixed (logit coordinates);
* the real fit's: the reproduce protocol's 40 expert demonstrations (``paper_split(seed)``'s
  training scenarios, 3 expert styles; 1,580 timesteps at seed 0), ``eta`` sampled (contrast
  coordinates), as ``excavator-jax fit`` and ``reproduce`` sample it.

:func:`compare` runs both samplers on one log density from the same starts (one prior draw per
chain, as ``inference.fit_nuts`` starts), 4 chains x (200 warm-up + 1,000 draws), both compiled
ahead of time with their chains by ``lax.map`` and the design a constant of both programs, and
reports effective samples per second (the smallest bulk ESS over the coordinates sampled /
seconds of warm-up and draws) beside each side's largest R-hat: a chain stuck somewhere is not
a fast sampler.

NumPyro runs as its users would, with its NUTS defaults (Stan's windowed adaptation of step size
and mass matrix, target acceptance 0.8, tree depth 10) plus the two settings of ours it offers:
a dense mass matrix (``dense_mass=True``) and the same parameterization (it samples the same
log density on the same coordinates). What it does not offer is the library's warm-up (a mode
search and the Laplace metric before a short adaptation).

NumPyro is an optional dependency (``pip install "excavator_jax[bench]"``): it is imported only
when its sampler is built, and :func:`require_numpyro` says in one line when it is missing.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core.errors import InputError
from excavator_jax.irl import inference
from excavator_jax.irl.dataset import FeatureDataset
from excavator_jax.irl.likelihood import Design, design_tensor, pad_to_bucket
from excavator_jax.irl.modules import default_modules
from excavator_jax.irl.synthetic import SyntheticConfig, synthetic_dataset

#: What ``bench`` records for each log density.
KEYS = (
    "blackjax_ess_per_s",
    "numpyro_ess_per_s",
    "ratio",
    "blackjax_rhat_max",
    "numpyro_rhat_max",
    "blackjax_s",
    "numpyro_s",
)

#: NumPyro's settings, as ``bench`` records them.
NUMPYRO_SETTINGS = {
    "kernel": "numpyro.infer.hmc.hmc(algo='NUTS')",
    "dense_mass": True,
    "target_accept_prob": 0.8,
    "max_tree_depth": 10,
    "adaptation": "NumPyro's default (Stan windows), step size and mass matrix",
    "parameterization": "the library's (same log density, same coordinates)",
}


def require_numpyro() -> None:
    """Raise ``InputError`` (one line, with the install command) when NumPyro is missing."""
    if importlib.util.find_spec("numpyro") is None:
        raise InputError(
            "bench: the nuts comparison needs NumPyro, which is not installed "
            '(pip install "excavator_jax[bench]"); --only eval_irl,env,scaling runs without it'
        )


@dataclass(frozen=True)
class NutsConfig:
    """What the ``nuts`` comparison times.

    Attributes:
      episodes, steps: the synthetic dataset's episodes and decisions per episode.
      chains, warmup, samples: of both samplers (the library's fit defaults).
      repeats: timed runs per side, the sides alternating (the median is reported), after an
        untimed first run of each.
      expert_episodes: training scenarios of the real fit's demonstrations (40: the protocol).
      styles: expert styles of those demonstrations.
      seed: seed of the data, the starts and the samplers.
      r, gamma, eta: θ of the synthetic dataset.
      bucket: both designs padded to a multiple of this many timesteps
        (``likelihood.pad_to_bucket``, as ``inference.fit_nuts`` pads), so that the samplers
        are the programs of fits of that bucket; None (the default): as they are.
    """

    episodes: int = 40
    steps: int = 50
    chains: int = 4
    warmup: int = 200
    samples: int = 1000
    repeats: int = 3
    expert_episodes: int = 40
    styles: int = 3
    seed: int = 0
    r: tuple[float, ...] = (0.3, 0.7)
    gamma: tuple[float, ...] = (0.6, 0.8)
    eta: float = 0.1
    bucket: int | None = None


def make_dataset(config: NutsConfig) -> FeatureDataset:
    theta = {"r": jnp.array(config.r), "gamma": jnp.array(config.gamma), "eta": config.eta}
    synth = SyntheticConfig(episodes=config.episodes, steps=config.steps)
    return synthetic_dataset(jax.random.key(config.seed), theta, default_modules(), synth)


def expert_design(config: NutsConfig, env=None) -> Design:
    """The design of the reproduce protocol's expert demonstrations (recorded here: the expert's
    styled rollouts on the protocol's training scenarios, then their features)."""
    from excavator_jax.agents import expert
    from excavator_jax.irl.features import LookaheadConfig, features_of_demos
    from excavator_jax.runs.demos import collect_styled_demos
    from excavator_jax.sim.env import default_env
    from excavator_jax.sim.scenarios import paper_split

    env = env or default_env()
    train = paper_split(config.seed)[0][: config.expert_episodes]
    demos = collect_styled_demos(
        expert.EXPERT,
        env,
        train,
        config.seed,
        styles=config.styles,
        chunk_size=1024,
        progress=False,
    )
    return design_tensor(features_of_demos(demos, env, LookaheadConfig()))  # as fit_demos does


def _padded(design: Design, config: NutsConfig) -> Design:
    return design if config.bucket is None else pad_to_bucket(design, config.bucket)


def make_numpyro_nuts(
    logdensity_fn: Callable,
    warmup: int,
    samples: int,
    target_accept_prob: float = NUMPYRO_SETTINGS["target_accept_prob"],
    statistics: bool = False,
):
    """``f(keys (C,), positions (C, ...)) -> draws (C, samples, ...)`` by NumPyro's NUTS kernel.

    NumPyro's own kernel and warm-up (:data:`NUMPYRO_SETTINGS`), chains by ``lax.map`` like the
    BlackJAX side. ``MCMC.run`` would recompile on every call, so the kernel is driven by a
    ``lax.scan`` compiled once. With ``statistics``, ``f`` returns ``(draws, stats)``, ``stats``
    holding every iteration's ``num_steps`` (leapfrog steps: gradient evaluations; warm-up
    iterations first), and the kept draws' ``accept_prob`` and ``diverging``, each ``(C, ...)``.
    """
    from numpyro.infer.hmc import hmc

    init_kernel, sample_kernel = hmc(potential_fn=lambda p: -logdensity_fn(p), algo="NUTS")

    def one_chain(key, position):
        state = init_kernel(
            position,
            num_warmup=warmup,
            rng_key=key,
            dense_mass=True,
            target_accept_prob=target_accept_prob,
        )

        def body(state, _):
            state = sample_kernel(state)
            if not statistics:
                return state, state.z
            return state, (state.z, state.num_steps, state.accept_prob, state.diverging)

        _, rows = jax.lax.scan(body, state, None, length=warmup + samples)
        if not statistics:
            return jax.tree.map(lambda x: x[warmup:], rows)
        draws, steps, accept, diverging = rows
        kept = {"accept_prob": accept[warmup:], "diverging": diverging[warmup:]}
        return jax.tree.map(lambda x: x[warmup:], draws), {"num_steps": steps, **kept}

    return jax.jit(lambda keys, positions: jax.lax.map(lambda a: one_chain(*a), (keys, positions)))


def _components(draws) -> list[np.ndarray]:
    out = []
    for x in jax.tree.leaves(draws):
        x = np.asarray(x).reshape(x.shape[0], x.shape[1], -1)
        out += [x[:, :, i] for i in range(x.shape[2])]
    return out


def min_ess(draws) -> float:
    """Smallest bulk ESS over the scalar components of ``{name: (C, S, ...)}`` draws."""
    return float(np.nanmin([inference.ess_bulk(x) for x in _components(draws)]))


def max_rhat(draws) -> float:
    """Largest R-hat over the scalar components (a constant component counts as stuck: inf)."""
    values = [inference.rhat(x) for x in _components(draws)]
    return float(max(np.inf if np.isnan(v) else v for v in values))


def alternate(sides: dict[str, Callable], repeats: int, seed: int) -> dict[str, list]:
    """``{name: [run(seed), run(seed + 1), ...]}``, ``repeats`` runs of each side, the sides
    taking turns (one pair per seed), so that a machine whose speed drifts during the comparison
    slows both alike."""
    runs = {name: [] for name in sides}
    for r in range(repeats):
        for name, run in sides.items():
            runs[name].append(run(seed + r))
    return runs


def compare(
    logdensity: Callable, design: Design, positions, config: NutsConfig, progress=print
) -> dict:
    """Both samplers on ``logdensity(position, design)`` from ``positions`` ``(C, ...)``."""
    c = config
    # Both programs close over the design, as NumPyro's users' do (``MCMC`` compiles for its
    # data by default): the library's fits pass it as traced data instead, one program for every
    # data set of a shape, about 6 % more per gradient on an idle machine (docs/performance.md).
    sampler = inference.build_sampler(
        lambda p, _: logdensity(p, design), positions, (), warmup=c.warmup, samples=c.samples
    )
    numpyro_fn = make_numpyro_nuts(lambda p: logdensity(p, design), c.warmup, c.samples)
    keys = jax.random.split(jax.random.key(c.seed), c.chains)
    numpyro_compiled = numpyro_fn.lower(keys, positions).compile()

    def blackjax(seed):
        trace = inference.run_sampler(sampler, jax.random.key(seed), positions)
        return trace.timing["sampling"], trace.position

    def numpyro(seed):
        keys = jax.random.split(jax.random.key(seed), c.chains)
        t0 = time.perf_counter()
        draws = jax.block_until_ready(numpyro_compiled(keys, positions))
        return time.perf_counter() - t0, draws

    blackjax(c.seed)  # first runs untimed
    numpyro(c.seed)
    timed = alternate({"blackjax": blackjax, "numpyro": numpyro}, c.repeats, c.seed + 1)
    sides = {}
    for name, runs in timed.items():
        rates = [min_ess(d) / s for s, d in runs]
        i = int(np.argsort(rates)[len(rates) // 2])  # the median run
        sides[name] = {
            "ess_per_s": rates[i],
            "rhat_max": max(max_rhat(d) for _, d in runs),
            "s": runs[i][0],
        }
        progress(f"    {name}: {sides[name]}")
    b, n = sides["blackjax"], sides["numpyro"]
    out = {
        "blackjax_ess_per_s": b["ess_per_s"],
        "numpyro_ess_per_s": n["ess_per_s"],
        "ratio": b["ess_per_s"] / n["ess_per_s"],
        "blackjax_rhat_max": b["rhat_max"],
        "numpyro_rhat_max": n["rhat_max"],
        "blackjax_s": b["s"],
        "numpyro_s": n["s"],
    }
    assert tuple(out) == KEYS
    return out


def synthetic_density(config: NutsConfig) -> tuple[Design, Any]:
    """``(design, starts)`` of the synthetic log density (``eta`` fixed, logit coordinates)."""
    design = _padded(design_tensor(make_dataset(config)), config)
    positions = inference.initial_positions(
        jax.random.key(config.seed),
        inference.Prior(),
        len(config.r),
        config.chains,
        sample_eta=False,
        coordinates="logit",
    )
    return design, positions


def fit_density(config: NutsConfig, env=None) -> tuple[Design, Any]:
    """``(design, starts)`` of the real fit's log density (``eta`` sampled, contrast
    coordinates)."""
    design = _padded(expert_design(config, env), config)
    positions = inference.initial_positions(
        jax.random.key(config.seed), inference.Prior(), design.num_modules, config.chains
    )
    return design, positions


def synthetic_pair(config: NutsConfig, progress=print) -> dict:
    """:func:`compare` on the synthetic log density (:func:`synthetic_density`)."""
    design, positions = synthetic_density(config)
    return compare(inference.log_posterior_fn(None), design, positions, config, progress)


def fit_pair(config: NutsConfig, env=None, progress=print) -> dict:
    """:func:`compare` on the real fit's log density (:func:`fit_density`)."""
    design, positions = fit_density(config, env)
    return compare(inference.log_posterior_fn(None), design, positions, config, progress)
