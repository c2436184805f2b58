"""Fitting θ: the NUTS posterior of a feature dataset, and a MAP estimate with optax."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import numpy as np
import optax

from excavator_jax.dataset import FeatureDataset
from excavator_jax.errors import InputError
from excavator_jax.inference.diagnostics import summarize
from excavator_jax.inference.nuts import run_nuts
from excavator_jax.inference.posterior import (
    Position,
    Prior,
    log_posterior_fn,
    to_constrained,
)
from excavator_jax.likelihood import Design, design_tensor
from excavator_jax.modules import Module

__all__ = ["FitResult", "fit_map", "fit_nuts"]


class FitResult(NamedTuple):
    """Result of :func:`fit_nuts`.

    Attributes:
      samples: Posterior draws in constrained space, ``{"r": (C, S, N), "gamma": (C, S, N)}`` and
        ``"eta": (C, S)`` when ``eta`` was sampled (a fixed ``eta`` is not a draw).
      params: Point estimate, the posterior mean: ``{"r": (N,), "gamma": (N,), "eta": ()}`` with
        ``r`` renormalised onto the simplex.
      summary: ``{name: {"mean", "q05", "q95", "rhat", "ess_bulk"}}`` per sampled parameter.
      diagnostics: ``rhat_max``, ``ess_bulk_min``, ``divergences`` (post-warmup), ``chains``,
        ``warmup``, ``samples``, ``acceptance`` (mean over draws), ``step_size`` (per chain).
      timing: Seconds: ``features`` (design tensor), ``compile`` (ahead-of-time compilation of
        warmup and sampling), ``sampling`` (warmup + draws, compiled), ``total`` (the whole call).
    """

    samples: dict[str, np.ndarray]
    params: dict[str, np.ndarray]
    summary: dict[str, dict[str, np.ndarray]]
    diagnostics: dict[str, Any]
    timing: dict[str, float]


def _initial_positions(
    key: jax.Array, num_modules: int, chains: int, prior: Prior, sample_eta: bool, dtype
) -> Position:
    """Uniform(-1, 1) in every unconstrained coordinate (around the prior mean for log eta)."""
    k_r, k_g, k_e = jax.random.split(key, 3)
    position = {
        "r_logits": jax.random.uniform(k_r, (chains, num_modules - 1), dtype, -1.0, 1.0),
        "gamma_logit": jax.random.uniform(k_g, (chains, num_modules), dtype, -1.0, 1.0),
    }
    if sample_eta:
        position["log_eta"] = prior.eta_log_mean + jax.random.uniform(
            k_e, (chains,), dtype, -1.0, 1.0
        )
    return position


def _to_constrained_host(position: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """:func:`to_constrained` of ``(C, S, ...)`` draws in numpy float64, without ``eta`` if fixed.

    Done on the host so that post-processing compiles nothing.
    """
    logits = np.asarray(position["r_logits"], np.float64)
    logits = np.concatenate([logits, np.zeros(logits.shape[:-1] + (1,))], axis=-1)
    logits = logits - logits.max(axis=-1, keepdims=True)
    r = np.exp(logits)
    out = {
        "r": r / r.sum(axis=-1, keepdims=True),
        "gamma": 1.0 / (1.0 + np.exp(-np.asarray(position["gamma_logit"], np.float64))),
    }
    if "log_eta" in position:
        out["eta"] = np.exp(np.asarray(position["log_eta"], np.float64))
    return out


def _as_design(dataset: FeatureDataset | Design, modules: Sequence[Module] | None) -> Design:
    if isinstance(dataset, Design):
        return dataset
    if not isinstance(dataset, FeatureDataset):
        raise TypeError(
            "inference takes a FeatureDataset (excavator_jax.features.features_of_demos makes one "
            f"from demonstrations; excavator_jax.pipeline.fit_demos does both), got "
            f"{type(dataset).__name__}"
        )
    return design_tensor(dataset, modules)


def fit_nuts(
    dataset: FeatureDataset,
    modules: Sequence[Module] | None = None,
    *,
    chains: int = 4,
    warmup: int = 500,
    samples: int = 1000,
    seed: int = 0,
    prior: Prior = Prior(),
    sample_eta: bool = False,
    progress: bool = True,
    blocks: int = 4,
    chain_method: str = "map",
) -> FitResult:
    """Posterior of ``theta`` by NUTS with per-chain window adaptation.

    Args:
      dataset: A :class:`FeatureDataset` (``features.features_of_demos`` of demonstrations).
      modules: The modules; the paper's two if None.
      chains: Number of independent chains.
      warmup: Adaptation steps per chain.
      samples: Draws kept per chain.
      seed: PRNG seed.
      prior: The prior; ``prior.eta`` is the fixed temperature when ``sample_eta`` is False.
      sample_eta: Sample ``eta`` under a LogNormal prior instead of fixing it.
      progress: Show a progress bar over the stages.
      blocks: Number of sampling blocks the progress bar advances over.
      chain_method: ``"map"`` (default, fastest on CPU) or ``"vmap"``; see :func:`run_nuts`.

    Returns:
      A :class:`FitResult`.
    """
    if chains < 1 or warmup < 1 or samples < 4:
        raise InputError(
            f"need chains >= 1, warmup >= 1 and samples >= 4; got {chains}, {warmup}, {samples}"
        )
    t_start = time.perf_counter()
    design = _as_design(dataset, modules)
    jax.block_until_ready(design)
    t_features = time.perf_counter() - t_start

    num_modules = design.num_modules
    key_init, key_run = jax.random.split(jax.random.key(seed))
    init = _initial_positions(key_init, num_modules, chains, prior, sample_eta, design.dist.dtype)
    trace = run_nuts(
        log_posterior_fn(design, prior),
        key_run,
        init,
        warmup=warmup,
        samples=samples,
        blocks=blocks if progress else 1,
        progress=progress,
        chain_method=chain_method,
    )
    samples_out = _to_constrained_host(trace.position)
    summary = summarize(samples_out)
    rhats = np.concatenate([np.ravel(s["rhat"]) for s in summary.values()])
    esses = np.concatenate([np.ravel(s["ess_bulk"]) for s in summary.values()])
    r_mean = summary["r"]["mean"]
    params = {
        "r": r_mean / r_mean.sum(),
        "gamma": summary["gamma"]["mean"],
        "eta": summary["eta"]["mean"] if sample_eta else np.asarray(prior.eta),
    }
    diagnostics = {
        "rhat_max": float(np.nanmax(rhats)) if np.isfinite(rhats).any() else float("nan"),
        "ess_bulk_min": float(np.nanmin(esses)) if np.isfinite(esses).any() else float("nan"),
        "divergences": int(np.sum(trace.is_divergent)),
        "chains": chains,
        "warmup": warmup,
        "samples": samples,
        "acceptance": float(np.mean(trace.acceptance_rate)),
        "step_size": trace.step_size,
    }
    timing = {
        "features": t_features,
        "compile": trace.timing["compile"],
        "sampling": trace.timing["sampling"],
        "total": time.perf_counter() - t_start,
    }
    return FitResult(samples_out, params, summary, diagnostics, timing)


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
      seed: PRNG seed of the starting point (uniform(-0.5, 0.5) in each coordinate).
      prior: The prior; ``prior.eta`` is used when ``eta`` is not fitted.
      sample_eta: Fit ``eta`` too (under its LogNormal prior).

    Returns:
      ``{"r": (N,), "gamma": (N,), "eta": ()}`` numpy arrays in constrained space.
    """
    design = _as_design(dataset, modules)
    num_modules = design.num_modules
    init = jax.tree.map(
        lambda x: 0.5 * x[0],
        _initial_positions(
            jax.random.key(seed), num_modules, 1, prior, sample_eta, design.dist.dtype
        ),
    )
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

    params = to_constrained(optimise(init), prior.eta)
    return {k: np.asarray(v) for k, v in params.items()}
