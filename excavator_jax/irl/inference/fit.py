"""Fitting θ: the NUTS posterior of a feature dataset, and a MAP estimate with optax."""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import numpy as np
import optax

from excavator_jax.core.errors import InputError
from excavator_jax.core.host import to_device
from excavator_jax.core.keys import split_seed
from excavator_jax.irl.dataset import FeatureDataset
from excavator_jax.irl.inference.diagnostics import summarize
from excavator_jax.irl.inference.nuts import NUTSTrace, build_sampler, run_sampler
from excavator_jax.irl.inference.posterior import (
    CONTRAST_DISTANCE,
    COORDINATES,
    Position,
    Prior,
    log_posterior_fn,
    sample_prior,
    to_constrained,
    to_unconstrained,
)
from excavator_jax.irl.inference.settings import NUTSConfig
from excavator_jax.irl.likelihood import DESIGN_BUCKET, Design, design_tensor, pad_to_bucket
from excavator_jax.irl.modules import Module

__all__ = [
    "CHAIN_BUCKET",
    "FIT_NUTS",
    "FitResult",
    "fit_map",
    "fit_nuts",
    "fit_result",
    "initial_positions",
]


class FitResult(NamedTuple):
    """Result of :func:`fit_nuts`.

    Attributes:
      samples: Posterior draws in constrained space, ``{"r": (C, S, N), "gamma": (C, S, N)}`` and
        ``"eta": (C, S)`` when ``eta`` was sampled (a fixed ``eta`` is not a draw).
      theta: Point estimate, the posterior mean: ``{"r": (N,), "gamma": (N,), "eta": ()}`` with
        ``r`` renormalised onto the simplex.
      summary: ``{name: {"mean", "q05", "q95", "rhat", "ess_bulk"}}`` per sampled parameter.
      diagnostics: ``rhat_max``, ``ess_bulk_min``, ``divergences`` (post-warmup), ``chains``,
        ``warmup``, ``samples``, ``acceptance`` (mean over draws), ``step_size`` (per chain),
        ``steps_per_draw`` (mean leapfrog steps), ``tree_depth_max``, ``gradients`` (leapfrog
        steps of warm-up and draws, all chains), ``coordinates``, ``adaptation``.
      timing: Seconds: ``features`` (design tensor), ``compile`` (ahead-of-time compilation of
        warm-up and sampling), ``warmup``, ``draws``, ``sampling`` (warm-up + draws, compiled),
        ``total`` (the whole call).
      trace: The sampler's :class:`NUTSTrace` (unconstrained draws and per-draw statistics).
    """

    samples: dict[str, np.ndarray]
    theta: dict[str, np.ndarray]
    summary: dict[str, dict[str, np.ndarray]]
    diagnostics: dict[str, Any]
    timing: dict[str, float]
    trace: NUTSTrace | None = None


def initial_positions(
    key: jax.Array,
    prior: Prior,
    num_modules: int,
    chains: int,
    *,
    sample_eta: bool = True,
    coordinates: str = "contrast",
) -> Position:
    """Over-dispersed starts: one draw of θ from the prior per chain, in ``coordinates``.

    A start from the prior is far wider than the posterior of any data set worth fitting, so
    chains that agree after warm-up (R-hat) have forgotten where they began. One jitted program
    (drawn op by op, the Dirichlet and Beta samplers' small programs cost seconds per process),
    drawn for a multiple of ``CHAIN_BUCKET`` chains and cut to ``chains``: JAX's draws of an
    array's first rows do not depend on how many rows follow, so the starts are those of
    ``chains`` chains, and fits of 1 to 8 chains share the program.
    """
    drawn = -(-int(chains) // CHAIN_BUCKET) * CHAIN_BUCKET
    starts = _prior_starts(key, prior, num_modules, drawn, sample_eta, coordinates)
    return jax.tree.map(lambda x: to_device(np.asarray(x)[:chains]), starts)


def prior_starts(
    seed: int,
    num_modules: int,
    chains: int,
    *,
    prior: Prior = Prior(),
    sample_eta: bool = True,
    coordinates: str | None = None,
) -> Position:
    """The starts :func:`fit_nuts` draws with these arguments when it is given no ``init``.

    They depend on neither the data nor the design, so a pipeline can draw them (and compile
    their program) before its demonstrations exist, and pass them as ``init``: the same fit.
    """
    coordinates = _coordinates(sample_eta, coordinates)
    key_init, _ = split_seed(seed)
    return initial_positions(
        key_init, prior, num_modules, chains, sample_eta=sample_eta, coordinates=coordinates
    )


#: Chains the prior starts are drawn for, a multiple of this (see :func:`initial_positions`).
CHAIN_BUCKET = 8


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4, 5))
def _prior_starts(key, prior, num_modules, chains, sample_eta, coordinates):
    theta = sample_prior(key, prior, num_modules, chains)
    return to_unconstrained(theta, sample_eta, coordinates=coordinates)


def _to_constrained_host(position: dict[str, np.ndarray], sample_eta: bool) -> dict:
    """:func:`to_constrained` of ``(C, S, ...)`` draws in numpy float64, without ``eta`` if fixed.

    Done on the host so that post-processing compiles nothing.
    """
    position = {k: np.asarray(v, np.float64) for k, v in position.items()}
    if "log_contrast" in position:
        decay = np.logaddexp(0.0, -position["gamma_logit"])  # -log sigmoid, stably
        log_w = position["log_contrast"] - np.log(-np.expm1(-decay * CONTRAST_DISTANCE))
        top = log_w.max(axis=-1, keepdims=True)
        w = np.exp(log_w - top)
        out = {
            "r": w / w.sum(axis=-1, keepdims=True),
            "gamma": 1.0 / (1.0 + np.exp(-position["gamma_logit"])),
            "eta": np.exp(-(np.log(w.sum(axis=-1)) + top[..., 0])),
        }
    else:
        logits = position["r_logits"]
        logits = np.concatenate([logits, np.zeros(logits.shape[:-1] + (1,))], axis=-1)
        r = np.exp(logits - logits.max(axis=-1, keepdims=True))
        out = {
            "r": r / r.sum(axis=-1, keepdims=True),
            "gamma": 1.0 / (1.0 + np.exp(-position["gamma_logit"])),
        }
        if "log_eta" in position:
            out["eta"] = np.exp(position["log_eta"])
    if not sample_eta:
        out.pop("eta", None)
    return out


def _as_design(dataset: FeatureDataset | Design, modules: Sequence[Module] | None) -> Design:
    if isinstance(dataset, Design):
        return dataset
    if not isinstance(dataset, FeatureDataset):
        raise TypeError(
            "inference takes a FeatureDataset (excavator_jax.irl.features.features_of_demos makes one "
            f"from demonstrations; excavator_jax.runs.fitting.fit_demos does both), got "
            f"{type(dataset).__name__}"
        )
    return design_tensor(dataset, modules)


def _coordinates(sample_eta: bool, coordinates: str | None) -> str:
    if coordinates is None:
        return "contrast" if sample_eta else "logit"
    if coordinates not in COORDINATES:
        raise InputError(f"coordinates must be one of {COORDINATES}, got {coordinates!r}")
    if coordinates == "contrast" and not sample_eta:
        raise InputError("the contrast coordinates hold eta: they need sample_eta=True")
    return coordinates


def fit_result(
    trace: NUTSTrace, prior: Prior, sample_eta: bool, adaptation: str = "laplace"
) -> FitResult:
    """The :class:`FitResult` of a sampler's trace (its ``timing`` without ``features``/``total``)."""
    samples_out = _to_constrained_host(trace.position, sample_eta)
    summary = summarize(samples_out)
    rhats = np.concatenate([np.ravel(s["rhat"]) for s in summary.values()])
    esses = np.concatenate([np.ravel(s["ess_bulk"]) for s in summary.values()])
    r_mean = summary["r"]["mean"]
    theta = {
        "r": r_mean / r_mean.sum(),
        "gamma": summary["gamma"]["mean"],
        "eta": summary["eta"]["mean"] if sample_eta else np.asarray(prior.eta),
    }
    chains, samples = trace.is_divergent.shape
    diagnostics = {
        "rhat_max": float(np.nanmax(rhats)) if np.isfinite(rhats).any() else float("nan"),
        "ess_bulk_min": float(np.nanmin(esses)) if np.isfinite(esses).any() else float("nan"),
        "divergences": int(np.sum(trace.is_divergent)),
        "chains": chains,
        "warmup": None,
        "samples": samples,
        "acceptance": float(np.mean(trace.acceptance_rate)),
        "step_size": trace.step_size,
        "steps_per_draw": float(np.mean(trace.num_integration_steps)),
        "tree_depth_max": int(np.max(trace.tree_depth)),
        "gradients": int(
            trace.gradients_per_step
            * (np.sum(trace.warmup_steps) + np.sum(trace.num_integration_steps))
        ),
        "coordinates": "contrast" if "log_contrast" in trace.position else "logit",
        "adaptation": adaptation,
    }
    return FitResult(samples_out, theta, summary, diagnostics, dict(trace.timing), trace)


#: NUTS as :func:`fit_nuts` runs it by default: ``NUTSConfig()`` in four sampling blocks.
FIT_NUTS = NUTSConfig(blocks=4)


def fit_nuts(
    dataset: FeatureDataset,
    modules: Sequence[Module] | None = None,
    *,
    chains: int = 4,
    seed: int = 0,
    prior: Prior = Prior(),
    sample_eta: bool = True,
    progress: bool = True,
    coordinates: str | None = None,
    init: Position | None = None,
    bucket: int | None = DESIGN_BUCKET,
    nuts: NUTSConfig = FIT_NUTS,
    **settings: Any,
) -> FitResult:
    """Posterior of ``theta`` by NUTS, every chain started from its own draw of the prior.

    Args:
      dataset: A :class:`FeatureDataset` (``features.features_of_demos`` of demonstrations).
      modules: The modules; the paper's two if None.
      chains: Number of independent chains.
      seed: PRNG seed (of the starts and of the chains).
      prior: The prior; ``prior.eta`` is the fixed temperature when ``sample_eta`` is False.
      sample_eta: Sample ``eta`` under its LogNormal prior (default). With ``eta`` fixed (at
        ``prior.eta``) a fit to human-like demonstrations is too flat a policy to finish episodes.
      progress: Show a progress bar over the stages.
      coordinates: ``"contrast"`` or ``"logit"``; default: contrast when ``eta`` is sampled.
      init: Starting positions ``(chains, ...)`` in those coordinates; default: prior draws.
      bucket: the design is padded to a multiple of this many timesteps
        (``likelihood.pad_to_bucket``: the same posterior; fits of one bucket share one compiled
        sampler); None: as it is.
      nuts: the sampler's settings (:class:`~excavator_jax.irl.inference.settings.NUTSConfig`:
        warm-up and draws per chain, blocks, adaptation, metric, ...).
      **settings: fields of ``nuts`` to change (``warmup=100, samples=500``, ...).

    Returns:
      A :class:`FitResult`.
    """
    nuts = nuts.replace(**settings)
    if chains < 1 or nuts.samples < 4:
        raise InputError(
            f"need chains >= 1, warmup >= 1 and samples >= 4; got {chains}, {nuts.warmup}, "
            f"{nuts.samples}"
        )
    coordinates = _coordinates(sample_eta, coordinates)
    t_start = time.perf_counter()
    design = _as_design(dataset, modules)
    if bucket is not None:
        design = pad_to_bucket(design, bucket)
    jax.block_until_ready(design)
    t_features = time.perf_counter() - t_start

    _, key_run = split_seed(seed)
    if init is None:
        init = prior_starts(
            seed,
            design.num_modules,
            chains,
            prior=prior,
            sample_eta=sample_eta,
            coordinates=coordinates,
        )
    sampler = build_sampler(log_posterior_fn(None, prior), init, design, nuts)
    trace = run_sampler(sampler, key_run, init, design, progress=progress)
    result = fit_result(trace, prior, sample_eta, nuts.adaptation)
    result.diagnostics["warmup"] = nuts.warmup
    result.diagnostics["design_timesteps"] = int(design.dist.shape[-1])
    timing = dict(result.timing, features=t_features, total=time.perf_counter() - t_start)
    return result._replace(timing=timing)


def fit_map(
    dataset: FeatureDataset,
    modules: Sequence[Module] | None = None,
    *,
    steps: int = 500,
    learning_rate: float = 0.05,
    seed: int = 0,
    prior: Prior = Prior(),
    sample_eta: bool = False,
) -> dict[str, np.ndarray]:
    """Maximum a posteriori ``theta`` by Adam on unconstrained coordinates.

    The objective is the constrained-space log posterior ``log L + log p(theta)`` (no Jacobian),
    so with the default uniform Dirichlet the ``r`` estimate is the maximum-likelihood one. The
    optimisation loop is one jitted ``lax.scan``.

    Args:
      dataset: A :class:`FeatureDataset`.
      modules: The modules; the paper's two if None.
      steps: Adam steps.
      learning_rate: Adam learning rate, in unconstrained units.
      seed: PRNG seed of the starting point (uniform(-0.5, 0.5) in each logit coordinate).
      prior: The prior; ``prior.eta`` is used when ``eta`` is not fitted.
      sample_eta: Fit ``eta`` too (under its LogNormal prior).

    Returns:
      ``{"r": (N,), "gamma": (N,), "eta": ()}`` numpy arrays in constrained space.
    """
    design = _as_design(dataset, modules)
    num_modules = design.num_modules
    k_r, k_g, k_e = split_seed(seed, 3)
    dtype = design.dist.dtype
    init = {
        "r_logits": jax.random.uniform(k_r, (num_modules - 1,), dtype, -0.5, 0.5),
        "gamma_logit": jax.random.uniform(k_g, (num_modules,), dtype, -0.5, 0.5),
    }
    if sample_eta:
        init["log_eta"] = prior.eta_log_mean + jax.random.uniform(k_e, (), dtype, -0.5, 0.5)
    objective = log_posterior_fn(design, prior, jacobian=False)
    optimizer = optax.adam(learning_rate)

    def loss(position):
        return -objective(position)

    @jax.jit
    def optimise(position):
        def step(carry, _):
            position, opt_state = carry
            value, grads = jax.value_and_grad(loss)(position)
            updates, opt_state = optimizer.update(grads, opt_state, position)
            return (optax.apply_updates(position, updates), opt_state), value

        (position, _), _ = jax.lax.scan(
            step, (position, optimizer.init(position)), None, length=steps
        )
        return position

    theta = to_constrained(optimise(init), prior.eta)
    return {k: np.asarray(v) for k, v in theta.items()}
