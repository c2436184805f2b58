"""Bayesian inference of the modular-reward parameters with BlackJAX NUTS, and a MAP fit.

Coordinates. NUTS runs on an unconstrained position, a dict of arrays:

* ``r_logits`` ``(N-1,)``: ``r = softmax([r_logits, 0])``, a bijection onto the open simplex;
* ``gamma_logit`` ``(N,)``: ``gamma = sigmoid(gamma_logit)``;
* ``log_eta`` ``()``: ``eta = exp(log_eta)``, present only when ``eta`` is sampled.

The log-density on these coordinates is ``log L + log p(theta) + log |d theta / d z|``. The
log-Jacobian of the simplex map is ``sum_i log r_i`` (all ``N`` weights), of the sigmoid
``log gamma + log(1 - gamma)``, of the exponential ``log eta``.

Sampling. :func:`fit_nuts` runs BlackJAX's Stan-style ``window_adaptation`` once *per chain*
(mapped over chains), so every chain tunes its own step size and diagonal mass matrix from its own start:
chains stay independent, which is what R-hat assumes, and a chain stuck in a bad region cannot
spoil the others' tuning. Sampling is a ``lax.scan`` of ``nuts.step`` per chain, the chains run
by ``lax.map`` (default; ``vmap`` on request, see :func:`run_nuts` for why), split into a few
equal blocks (one compiled function, called repeatedly) so a progress bar can
advance between them. Both are compiled ahead of time (``jit(...).lower(...).compile()``), which
is what the ``compile`` timing measures.

Diagnostics (:func:`rhat`, :func:`ess_bulk`) follow Vehtari, Gelman, Simpson, Carpenter and Bürkner
(2021), "Rank-normalization, folding, and localization": split chains, rank-normalise, and use
Geyer's initial monotone sequence for the autocorrelation sum.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import blackjax
import jax
import jax.numpy as jnp
import numpy as np
import optax
from blackjax.adaptation.base import get_filter_adapt_info_fn
from jax.scipy.special import betaln, gammaln
from scipy.special import ndtri
from scipy.stats import rankdata
from tqdm.auto import tqdm

from excavator_jax import fileio
from excavator_jax.dataset import FeatureDataset
from excavator_jax.likelihood import (
    Design,
    design_tensor,
    lean_design,
    log_likelihood_from_log_gamma,
    validate_params,
)
from excavator_jax.modules import Module, default_modules, module_from_dict, module_to_dict

__all__ = [
    "CHAIN_METHODS",
    "DEFAULT_ETA",
    "FitResult",
    "NUTSTrace",
    "Prior",
    "data_info",
    "ess_bulk",
    "fit_map",
    "fit_nuts",
    "fit_to_json",
    "log_jacobian",
    "log_posterior_fn",
    "log_prior_fn",
    "params_from_json",
    "plot_traces",
    "rhat",
    "run_nuts",
    "summarize",
    "to_constrained",
    "to_unconstrained",
]

Params = dict[str, jax.Array]
Position = dict[str, jax.Array]

#: Default softmax temperature. ``Q`` is a sum of ``r_n u_n gamma ** d`` terms with ``sum r = 1``,
#: so action values are O(1) and differ between actions by O(0.1-1). ``eta = 0.1`` turns such
#: differences into log-odds of O(1-10): a peaked but not deterministic policy. With ``r`` on the
#: simplex, ``eta`` sets the overall scale of the reward, so fixing it is what makes ``r``
#: identifiable as relative importance; sample it (``sample_eta=True``) to learn the noise level.
DEFAULT_ETA = 0.1


@dataclass(frozen=True)
class Prior:
    """Prior on ``theta = (r, gamma, eta)``.

    Attributes:
      alpha: Concentration of the symmetric Dirichlet on ``r``; 1 is uniform on the simplex.
      gamma_a: First shape of the Beta prior on each ``gamma_n``.
      gamma_b: Second shape. ``Beta(2, 2)`` is weakly informative: mean 0.5, vanishing density at 0
        and 1, so the discount stays away from the degenerate ends unless the data insist.
      eta: The fixed temperature used when ``eta`` is not sampled (dimensionless).
      eta_log_mean: Mean of ``log eta`` under the LogNormal prior used when ``eta`` is sampled.
      eta_log_std: Standard deviation of ``log eta`` under that prior.
    """

    alpha: float = 1.0
    gamma_a: float = 2.0
    gamma_b: float = 2.0
    eta: float = DEFAULT_ETA
    eta_log_mean: float = math.log(DEFAULT_ETA)
    eta_log_std: float = 1.0

    def __post_init__(self) -> None:
        for name in ("alpha", "gamma_a", "gamma_b", "eta", "eta_log_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Prior.{name} must be positive and finite, got {value}")
        if not math.isfinite(self.eta_log_mean):
            raise ValueError(f"Prior.eta_log_mean must be finite, got {self.eta_log_mean}")


# --------------------------------------------------------------------------------------------
# Coordinates


def to_constrained(position: Position, eta: float = DEFAULT_ETA) -> Params:
    """Maps an unconstrained position to ``{"r", "gamma", "eta"}``.

    Args:
      position: ``{"r_logits": (N-1,), "gamma_logit": (N,)[, "log_eta": ()]}``.
      eta: The temperature to use when ``position`` has no ``log_eta``.

    Returns:
      ``{"r": (N,) on the simplex, "gamma": (N,) in (0, 1), "eta": () > 0}``.
    """
    logits = position["r_logits"]
    logits = jnp.concatenate([logits, jnp.zeros(logits.shape[:-1] + (1,), logits.dtype)], -1)
    if "log_eta" in position:
        eta_value = jnp.exp(position["log_eta"])
    else:
        eta_value = jnp.asarray(eta, dtype=logits.dtype)
    return {
        "r": jax.nn.softmax(logits, axis=-1),
        "gamma": jax.nn.sigmoid(position["gamma_logit"]),
        "eta": eta_value,
    }


def to_unconstrained(params: Params, sample_eta: bool = False) -> Position:
    """Inverse of :func:`to_constrained` (``r`` must be in the open simplex).

    Args:
      params: ``{"r": (N,), "gamma": (N,), "eta": ()}``.
      sample_eta: Whether to include ``log_eta``.

    Returns:
      The unconstrained position.
    """
    log_r = jnp.log(params["r"])
    gamma = params["gamma"]
    position = {
        "r_logits": log_r[..., :-1] - log_r[..., -1:],
        "gamma_logit": jnp.log(gamma) - jnp.log1p(-gamma),
    }
    if sample_eta:
        position["log_eta"] = jnp.log(params["eta"])
    return position


def _log_parts(position: Position) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``log r`` ``(N,)``, ``log gamma`` and ``log(1 - gamma)`` ``(N,)``, computed stably."""
    logits = position["r_logits"]
    logits = jnp.concatenate([logits, jnp.zeros((1,), logits.dtype)])
    z = position["gamma_logit"]
    return jax.nn.log_softmax(logits), jax.nn.log_sigmoid(z), jax.nn.log_sigmoid(-z)


def log_jacobian(position: Position) -> jax.Array:
    """``log |det d theta / d z|`` of :func:`to_constrained`, a scalar.

    The simplex part is the determinant of the Jacobian of ``z -> r[:N-1]``, which equals
    ``prod_{i=1}^{N} r_i``; the sigmoid part is ``sum log gamma (1 - gamma)``; ``eta = exp``
    contributes ``log_eta``.
    """
    log_r, log_g, log_1mg = _log_parts(position)
    out = jnp.sum(log_r) + jnp.sum(log_g + log_1mg)
    if "log_eta" in position:
        out = out + position["log_eta"]
    return out


def _log_prior_constrained(
    prior: Prior, position: Position, log_r: jax.Array, log_g: jax.Array, log_1mg: jax.Array
) -> jax.Array:
    """Normalised log prior density of ``theta`` in constrained coordinates."""
    n = log_r.shape[0]
    a, b, alpha = prior.gamma_a, prior.gamma_b, prior.alpha
    out = gammaln(n * alpha) - n * gammaln(alpha) + (alpha - 1.0) * jnp.sum(log_r)
    out = out + jnp.sum((a - 1.0) * log_g + (b - 1.0) * log_1mg - betaln(a, b))
    if "log_eta" in position:
        y = position["log_eta"]
        s = prior.eta_log_std
        out = (
            out - y - jnp.log(s * jnp.sqrt(2 * jnp.pi)) - 0.5 * ((y - prior.eta_log_mean) / s) ** 2
        )
    return out


def log_prior_fn(prior: Prior = Prior()) -> Callable[[Position], jax.Array]:
    """``f(position)``: log prior density of the *unconstrained* position (Jacobian included).

    Sampling this density and mapping through :func:`to_constrained` gives Dirichlet draws of
    ``r``, Beta draws of ``gamma`` and LogNormal draws of ``eta``.
    """

    def log_prior(position: Position) -> jax.Array:
        log_r, log_g, log_1mg = _log_parts(position)
        return _log_prior_constrained(prior, position, log_r, log_g, log_1mg) + log_jacobian(
            position
        )

    return log_prior


def log_posterior_fn(
    design: Design, prior: Prior = Prior(), *, jacobian: bool = True
) -> Callable[[Position], jax.Array]:
    """``f(position)``: unnormalised log posterior on unconstrained coordinates.

    Args:
      design: From :func:`excavator_jax.likelihood.design_tensor`.
      prior: The prior; ``prior.eta`` is used when the position has no ``log_eta``.
      jacobian: Include the log-Jacobian (True for sampling; False gives the constrained-space
        posterior density, whose maximum is the usual MAP estimate).

    Returns:
      A pure, unjitted function of the position returning a scalar.
    """
    lean = lean_design(design)

    def log_posterior(position: Position) -> jax.Array:
        log_r, log_g, log_1mg = _log_parts(position)
        if "log_eta" in position:
            eta = jnp.exp(position["log_eta"])
        else:
            eta = jnp.asarray(prior.eta, design.dist.dtype)
        out = log_likelihood_from_log_gamma(jnp.exp(log_r), log_g, eta, lean)
        out = out + _log_prior_constrained(prior, position, log_r, log_g, log_1mg)
        if jacobian:
            out = out + jnp.sum(log_r) + jnp.sum(log_g + log_1mg)
            if "log_eta" in position:
                out = out + position["log_eta"]
        return out

    return log_posterior


# --------------------------------------------------------------------------------------------
# Diagnostics (host-side numpy; inputs are (chains, draws))


def _split_chains(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    half = x.shape[1] // 2
    return np.concatenate([x[:, :half], x[:, x.shape[1] - half :]], axis=0)


def _rank_normalise(x: np.ndarray) -> np.ndarray:
    ranks = rankdata(x, method="average").reshape(x.shape)
    return ndtri((ranks - 0.375) / (x.size + 0.25))


def _basic_rhat(x: np.ndarray) -> float:
    n = x.shape[1]
    within = np.mean(np.var(x, axis=1, ddof=1))
    between = n * np.var(np.mean(x, axis=1), ddof=1)
    if within <= 0:
        return float("nan")
    var_plus = (n - 1) / n * within + between / n
    return float(np.sqrt(var_plus / within))


def rhat(x: np.ndarray) -> float:
    """Rank-normalised split R-hat of one scalar quantity.

    The maximum of the bulk R-hat (rank-normalised draws) and the tail R-hat (rank-normalised
    draws folded about the median), as recommended by Vehtari et al. (2021).

    Args:
      x: ``(chains, draws)`` draws, ``draws >= 4``.

    Returns:
      R-hat; about 1 for converged chains, ``nan`` when the draws are constant.
    """
    split = _split_chains(x)
    if np.ptp(split) == 0:
        return float("nan")
    bulk = _basic_rhat(_rank_normalise(split))
    folded = np.abs(split - np.median(split))
    tail = _basic_rhat(_rank_normalise(folded))
    return float(max(bulk, tail))


def _autocovariance(x: np.ndarray) -> np.ndarray:
    """Biased autocovariance of each row of ``x`` ``(chains, n)`` via FFT."""
    n = x.shape[1]
    centred = x - x.mean(axis=1, keepdims=True)
    size = 2 ** int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(centred, n=size, axis=1)
    return np.fft.irfft(f * np.conj(f), n=size, axis=1)[:, :n] / n


def _ess(x: np.ndarray) -> float:
    """ESS of ``(chains, n)`` draws with Geyer's initial monotone sequence (Stan's estimator)."""
    chains, n = x.shape
    if n < 4:
        return float("nan")
    acov = _autocovariance(x)
    chain_var = acov[:, 0] * n / (n - 1)
    mean_var = chain_var.mean()
    var_plus = mean_var * (n - 1) / n
    if chains > 1:
        var_plus += np.var(x.mean(axis=1), ddof=1)
    if var_plus <= 0:
        return float("nan")
    rho = 1.0 - (mean_var - acov.mean(axis=0)) / var_plus  # (n,)
    rho[0] = 1.0
    # Initial positive sequence: sum pairs (rho_{2k} + rho_{2k+1}) while they are positive.
    pairs = rho[: 2 * (n // 2)].reshape(-1, 2).sum(axis=1)
    positive = pairs > 0
    num_pairs = int(np.argmin(positive)) if not positive.all() else len(pairs)
    pairs = pairs[:num_pairs]
    # Initial monotone sequence: make the pair sums non-increasing.
    pairs = np.minimum.accumulate(pairs)
    tau = -1.0 + 2.0 * pairs.sum()
    ess = chains * n / tau
    return float(min(ess, chains * n * np.log10(chains * n)))


def ess_bulk(x: np.ndarray) -> float:
    """Bulk effective sample size of one scalar quantity.

    Args:
      x: ``(chains, draws)`` draws.

    Returns:
      The ESS of the rank-normalised split chains (Vehtari et al. 2021); ``nan`` for constant draws.
    """
    split = _split_chains(x)
    if np.ptp(split) == 0:
        return float("nan")
    return _ess(_rank_normalise(split))


def _scalar_components(samples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{"r[0]": (chains, draws), ...}`` for every scalar of every parameter."""
    out = {}
    for name, value in samples.items():
        value = np.asarray(value)
        if value.ndim == 2:
            out[name] = value
        else:
            for i in range(value.shape[2]):
                out[f"{name}[{i}]"] = value[:, :, i]
    return out


def summarize(samples: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Posterior mean and 5 % / 95 % quantiles of each parameter.

    Args:
      samples: ``{name: (chains, draws, ...)}``.

    Returns:
      ``{name: {"mean", "q05", "q95", "rhat", "ess_bulk"}}``, each of the parameter's trailing
      shape (``rhat`` / ``ess_bulk`` per scalar component).
    """
    out = {}
    for name, value in samples.items():
        value = np.asarray(value, np.float64)
        flat = value.reshape((-1,) + value.shape[2:])
        comps = value.reshape(value.shape[:2] + (-1,))
        out[name] = {
            "mean": flat.mean(axis=0),
            "q05": np.quantile(flat, 0.05, axis=0),
            "q95": np.quantile(flat, 0.95, axis=0),
            "rhat": np.array([rhat(comps[..., i]) for i in range(comps.shape[-1])]).reshape(
                value.shape[2:]
            ),
            "ess_bulk": np.array([ess_bulk(comps[..., i]) for i in range(comps.shape[-1])]).reshape(
                value.shape[2:]
            ),
        }
    return out


# --------------------------------------------------------------------------------------------
# NUTS


class NUTSTrace(NamedTuple):
    """Draws and per-draw statistics of :func:`run_nuts`.

    Attributes:
      position: Unconstrained positions, pytree of ``(chains, samples, ...)``.
      is_divergent: ``(chains, samples)`` bool.
      acceptance_rate: ``(chains, samples)`` float, mean Metropolis acceptance of the trajectory.
      num_integration_steps: ``(chains, samples)`` int, leapfrog steps (= gradient evaluations).
      step_size: ``(chains,)`` adapted step size.
      timing: ``{"compile", "warmup", "sampling"}`` seconds (``sampling`` includes warmup).
    """

    position: Position
    is_divergent: np.ndarray
    acceptance_rate: np.ndarray
    num_integration_steps: np.ndarray
    step_size: np.ndarray
    timing: dict[str, float]


#: How :func:`run_nuts` runs chains: ``"map"`` (``lax.map``, one after the other) or ``"vmap"``.
CHAIN_METHODS = ("map", "vmap")


def _over_chains(fn: Callable, chain_method: str) -> Callable:
    """Applies ``fn`` to every chain (leading axis of every argument)."""
    if chain_method == "vmap":
        return jax.vmap(fn)
    return lambda *args: jax.lax.map(lambda a: fn(*a), args)


def _make_warmup_fn(logdensity_fn: Callable, num_steps: int, chain_method: str) -> Callable:
    """``f(keys (C,), positions (C, ...)) -> (states, parameters)``: per-chain window adaptation."""

    def one_chain(key, position):
        warmup = blackjax.window_adaptation(
            blackjax.nuts, logdensity_fn, adaptation_info_fn=get_filter_adapt_info_fn()
        )
        (state, parameters), _ = warmup.run(key, position, num_steps=num_steps)
        return state, parameters

    return _over_chains(one_chain, chain_method)


def _make_sample_fn(logdensity_fn: Callable, num_steps: int, chain_method: str) -> Callable:
    """``f(keys (C,), states, parameters) -> (states, draws)``: a scan of NUTS steps per chain."""

    def one_chain(key, state, parameters):
        kernel = blackjax.nuts(logdensity_fn, **parameters)

        def body(state, key):
            state, info = kernel.step(key, state)
            stats = (info.is_divergent, info.acceptance_rate, info.num_integration_steps)
            return state, (state.position, *stats)

        return jax.lax.scan(body, state, jax.random.split(key, num_steps))

    return _over_chains(one_chain, chain_method)


def run_nuts(
    logdensity_fn: Callable[[Position], jax.Array],
    key: jax.Array,
    initial_positions: Position,
    *,
    warmup: int = 500,
    samples: int = 1000,
    blocks: int = 1,
    progress: bool = False,
    chain_method: str = "map",
) -> NUTSTrace:
    """Window adaptation and NUTS sampling of any log-density, vmapped over chains.

    This is the sampler behind :func:`fit_nuts`, usable on its own (e.g. on the prior alone).
    It compiles two functions ahead of time: the vmapped warmup and one sampling block; the
    sampling block is called ``blocks`` times (``samples`` is rounded up to a multiple of
    ``blocks`` for the run and trimmed afterwards).

    Args:
      logdensity_fn: Pure function of one unconstrained position returning a scalar.
      key: PRNG key.
      initial_positions: Pytree with a leading chains axis ``(C, ...)``.
      warmup: Adaptation steps per chain (discarded).
      samples: Draws kept per chain.
      blocks: Number of sampling blocks (for progress reporting).
      progress: Show a tqdm bar over compile, warmup and the sampling blocks.
      chain_method: ``"map"`` runs the chains one after another with ``lax.map``; ``"vmap"``
        batches them. On CPU ``"map"`` is the default because a vmapped NUTS step turns every
        data-dependent ``while`` into masked work for all chains and waits for the slowest one:
        measured on 2 CPU cores, 4 chains x 1,000 draws ran 3x faster and compiled 3x faster
        with ``"map"``. ``"vmap"`` can pay off on accelerators.

    Returns:
      A :class:`NUTSTrace`.
    """
    if chain_method not in CHAIN_METHODS:
        raise ValueError(f"chain_method must be one of {CHAIN_METHODS}, got {chain_method!r}")
    chains = jax.tree.leaves(initial_positions)[0].shape[0]
    blocks = max(1, min(blocks, samples))
    block_size = -(-samples // blocks)
    key_warm, key_sample = jax.random.split(key)
    warm_keys = jax.random.split(key_warm, chains)
    bar = tqdm(total=2 + blocks, desc="NUTS", disable=not progress, leave=False)

    t0 = time.perf_counter()
    bar.set_postfix_str("compile")
    warmup_fn = jax.jit(_make_warmup_fn(logdensity_fn, warmup, chain_method))
    warmup_compiled = warmup_fn.lower(warm_keys, initial_positions).compile()
    state_shapes, param_shapes = warmup_compiled.out_info  # no second trace
    sample_fn = jax.jit(_make_sample_fn(logdensity_fn, block_size, chain_method))
    sample_compiled = sample_fn.lower(warm_keys, state_shapes, param_shapes).compile()
    t_compile = time.perf_counter() - t0
    bar.update(1)

    t1 = time.perf_counter()
    bar.set_postfix_str("warmup")
    states, parameters = jax.block_until_ready(warmup_compiled(warm_keys, initial_positions))
    t_warmup = time.perf_counter() - t1
    bar.update(1)
    draws = []
    for i, block_key in enumerate(jax.random.split(key_sample, blocks)):
        bar.set_postfix_str(f"sampling {i + 1}/{blocks}")
        states, block = sample_compiled(jax.random.split(block_key, chains), states, parameters)
        draws.append(jax.block_until_ready(block))
        bar.update(1)
    t_sampling = time.perf_counter() - t1
    bar.close()

    def cat(*xs):
        return np.concatenate([np.asarray(x) for x in xs], axis=1)[:, :samples]

    position, divergent, acceptance, steps = jax.tree.map(cat, *draws)
    return NUTSTrace(
        position=position,
        is_divergent=divergent,
        acceptance_rate=acceptance,
        num_integration_steps=steps,
        step_size=np.asarray(parameters["step_size"]),
        timing={"compile": t_compile, "warmup": t_warmup, "sampling": t_sampling},
    )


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


def _as_design(dataset: Any, modules: Sequence[Module] | None) -> Design:
    if isinstance(dataset, Design):
        return dataset
    if not isinstance(dataset, FeatureDataset):
        from excavator_jax.features import features_of_demos

        dataset = features_of_demos(dataset)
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
      dataset: A :class:`FeatureDataset` (or raw demonstrations, passed through
        ``excavator_jax.features.features_of_demos``).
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
        raise ValueError(
            f"need chains >= 1, warmup >= 1 and samples >= 4; got {chains}, {warmup}, {samples}"
        )
    t_start = time.perf_counter()
    design = _as_design(dataset, modules)
    jax.block_until_ready(design)
    t_features = time.perf_counter() - t_start

    num_modules = design.dist.shape[0]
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


# --------------------------------------------------------------------------------------------
# MAP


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
      dataset: A :class:`FeatureDataset` (or raw demonstrations, see :func:`fit_nuts`).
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
    num_modules = design.dist.shape[0]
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


# --------------------------------------------------------------------------------------------
# Serialisation and plots


def data_info(dataset: FeatureDataset) -> dict[str, int]:
    """``{"episodes": E, "timesteps": number of valid timesteps}`` for :func:`fit_to_json`."""
    valid = np.asarray(dataset.valid)
    return {"episodes": int(valid.shape[0]), "timesteps": int(valid.sum())}


def _tolist(x: Any) -> Any:
    x = np.asarray(x)
    return float(x) if x.ndim == 0 else x.astype(float).tolist()


def fit_to_json(
    result: FitResult, modules: Sequence[Module], data_info: dict[str, int]
) -> dict[str, Any]:
    """A JSON-ready record of a fit.

    Args:
      result: From :func:`fit_nuts`.
      modules: The modules the fit used (same order as ``r`` and ``gamma``).
      data_info: ``{"episodes", "timesteps"}``, e.g. from :func:`data_info`.

    Returns:
      A dict with exactly the keys ``modules`` (list of module dicts), ``params`` (the point
      estimate: ``{"r": [...], "gamma": [...], "eta": float}``), ``posterior`` (nested per
      parameter: ``{"r": {"mean": [...], "q05": [...], "q95": [...]}, "gamma": {...}}``, plus
      ``"eta"`` with scalar entries when it was sampled), ``diagnostics`` (``rhat_max``,
      ``ess_bulk_min``, ``divergences``, ``chains``, ``warmup``, ``samples``), ``timing_s``
      (``features``, ``compile``, ``sampling``, ``total``) and ``data`` (``episodes``,
      ``timesteps``).
    """
    diag_keys = ("rhat_max", "ess_bulk_min", "divergences", "chains", "warmup", "samples")
    out = {
        "modules": [module_to_dict(m) for m in modules],
        "params": {k: _tolist(result.params[k]) for k in ("r", "gamma", "eta")},
        "posterior": {
            name: {stat: _tolist(s[stat]) for stat in ("mean", "q05", "q95")}
            for name, s in result.summary.items()
        },
        "diagnostics": {
            k: (
                int(result.diagnostics[k])
                if k != "rhat_max" and k != "ess_bulk_min"
                else float(result.diagnostics[k])
            )
            for k in diag_keys
        },
        "timing_s": {
            k: float(result.timing[k]) for k in ("features", "compile", "sampling", "total")
        },
        "data": {"episodes": int(data_info["episodes"]), "timesteps": int(data_info["timesteps"])},
    }
    json.dumps(out)  # fail here, not in the caller's writer, if anything is not JSON
    return out


def params_from_json(d: dict[str, Any]) -> tuple[Params, tuple[Module, ...]]:
    """Parameters and modules from a :func:`fit_to_json` record or a file holding only ``params``.

    Args:
      d: A dict with ``params`` (``{"r", "gamma", "eta"}``) and optionally ``modules``
        (defaults to :func:`excavator_jax.modules.default_modules`).

    Returns:
      ``(params, modules)`` with ``params`` as float arrays.

    Raises:
      ValueError: When ``params`` is missing, not numbers or outside its domain, or ``modules``
        is not a list of valid module dicts; the message names the entry.
    """
    if not isinstance(d, dict):
        raise ValueError(f"expected a JSON object with 'params', got {type(d).__name__}")
    if "params" not in d:
        raise ValueError("JSON record has no 'params'")
    if "modules" in d:
        listed = d["modules"]
        if not isinstance(listed, list) or not listed:
            raise ValueError(
                f"'modules': expected a non-empty list of module objects, got {listed!r}"
            )
        modules = []
        for i, m in enumerate(listed):
            if not isinstance(m, dict):
                raise ValueError(f"'modules'[{i}]: expected a module object, got {m!r}")
            try:
                modules.append(module_from_dict(m))
            except (TypeError, ValueError) as err:
                raise ValueError(f"'modules'[{i}]: {err}") from None
        modules = tuple(modules)
    else:
        modules = default_modules()
    raw = d["params"]
    if not isinstance(raw, dict):
        raise ValueError(f"'params': expected an object with r, gamma, eta, got {raw!r}")
    params = {}
    for k in ("r", "gamma", "eta"):
        if k not in raw:
            continue
        try:
            params[k] = np.asarray(raw[k], np.float64)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"params['{k}']: expected numbers, got {raw[k]!r}") from None
    validate_params(params, len(modules))
    return {k: jnp.asarray(v) for k, v in params.items()}, modules


def plot_traces(result: FitResult, path: str) -> None:
    """Writes a PNG of post-warmup chain traces, one panel per scalar parameter.

    Like the paper's Figure 2: draw index on the x axis, one colour per chain.

    Args:
      result: From :func:`fit_nuts`.
      path: Output file (PNG).
    """
    # A bare Figure renders with the Agg canvas and leaves pyplot's global state alone.
    from matplotlib.figure import Figure

    comps = _scalar_components(result.samples)
    fig = Figure(figsize=(8, 1.8 * len(comps)))
    axes = fig.subplots(len(comps), 1, sharex=True, squeeze=False)
    for ax, (name, value) in zip(axes[:, 0], comps.items(), strict=True):
        for c in range(value.shape[0]):
            ax.plot(value[c], lw=0.6, color=f"C{c}", label=f"chain {c}")
        ax.set_ylabel(name)
    axes[0, 0].legend(loc="upper right", fontsize="small", ncol=value.shape[0])
    axes[-1, 0].set_xlabel("draw (after warm-up)")
    fig.tight_layout()
    fileio.save_figure(fig, path, dpi=120)
