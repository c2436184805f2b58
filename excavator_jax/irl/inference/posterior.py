"""The posterior's coordinates and densities: priors, bijections, log-Jacobians.

NUTS runs on an unconstrained position, a dict of arrays, in one of two coordinate systems
(:data:`COORDINATES`); the keys of a position say which.

``"contrast"`` (the default when ``eta`` is sampled): ``log_contrast`` and ``gamma_logit``, both
``(N,)``, with ``D`` = :data:`CONTRAST_DISTANCE`::

    gamma_n    = sigmoid(gamma_logit_n)
    contrast_n = r_n (1 - gamma_n ** D) / eta          (log-odds, dimensionless)

  ``contrast_n`` is how much more module ``n``'s reward makes the demonstrator prefer an object
  at distance 0 over one at distance ``D``, in log-odds: what the data measure. Back:
  ``w_n = contrast_n / (1 - gamma_n ** D) = r_n / eta``, ``eta = 1 / sum_n w_n``, ``r = w eta``.
  In ``(r, gamma, eta)`` the posterior has a ridge: as ``gamma -> 1`` the logits ``Q / eta``
  become linear in the distances, and only ``r_n ln(1/gamma_n) / eta`` matters, so ``gamma_n -> 1``
  with ``eta -> 0`` at that product's value fits as well; a chain can freeze on it (one did,
  under NumPyro, at ``gamma_2 = 0.99997``, ``eta = 2e-5``). Here the ridge is the plain direction
  ``gamma_logit -> +inf`` at fixed ``contrast`` (``contrast -> D r ln(1/gamma) / eta``), along
  which the likelihood flattens to the linear model and the prior decays exponentially (Beta's
  ``(1 - gamma)`` factor and the LogNormal on ``eta`` both shrink with ``1 - gamma``): no funnel.
  On the fit of 40 expert demonstrations the posterior is then close to Gaussian: about 6
  leapfrog steps per draw with a dense metric, against about 40 before, and a bulk ESS of about
  3,000 of 4,000 draws. Two choices made it so, both measured: the contrast rather than the slope
  ``r ln(1/gamma) / eta`` (bulk ESS about 1,350, down to 335 in one fit of eight), and the
  discount's logit rather than ``log ln(1/gamma)``, under which Beta's ``gamma ** (a - 1)`` is a
  double-exponential wall as ``gamma -> 0``: in the simulated fits of ``calibrate``, where a
  module often barely acts, chains diverged against it (ten hard fits: R-hat up to 1.46 and 653
  divergences, against 1.03 and 36 with the logit).

``"logit"`` (the only one when ``eta`` is fixed): ``r_logits`` ``(N-1,)`` with
  ``r = softmax([r_logits, 0])``; ``gamma_logit`` ``(N,)``; and ``log_eta`` ``()`` when ``eta`` is
  sampled.

The log-density on either is ``log L + log p(theta) + log |d theta / d z|`` with the same prior on
``theta`` (:class:`Prior`), so both give the same posterior of ``(r, gamma, eta)``. The
log-Jacobians (:func:`log_jacobian`), with ``theta`` measured as ``(r_1..r_{N-1}, gamma, eta)``:
logit, ``sum log r + sum log gamma (1 - gamma) [+ log eta]``; contrast,
``log eta + sum log r + sum log gamma (1 - gamma)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import betaln, gammaln

from excavator_jax.core.errors import InputError
from excavator_jax.core.host import entry_point
from excavator_jax.irl.likelihood import Design, log_likelihood_from_weights

__all__ = [
    "CONTRAST_DISTANCE",
    "COORDINATES",
    "DEFAULT_ETA",
    "LogPosterior",
    "Theta",
    "Position",
    "Prior",
    "coordinates_of",
    "log_jacobian",
    "log_posterior_fn",
    "log_prior_fn",
    "sample_prior",
    "to_constrained",
    "to_unconstrained",
]

Theta = dict[str, jax.Array]
Position = dict[str, jax.Array]

#: Coordinate systems of a position: ``"contrast"`` (``log_contrast``, ``gamma_logit``; ``eta``
#: sampled) and ``"logit"`` (``r_logits``, ``gamma_logit`` and, when sampled, ``log_eta``).
COORDINATES = ("contrast", "logit")

#: ``D`` of the contrast coordinates, in each module's distance unit (decisions or metres): the
#: cap of the temporal distances at the default lookahead (8 decisions + 1), and a far spatial
#: distance (the 95th percentile of the dump area's distance in the expert demonstrations is
#: 10.5 m, its median 4.8 m). Any ``D`` gives the same posterior of θ; this one made it closest to
#: Gaussian (bulk ESS of 2,300-3,350 of 4,000 draws over eight fits; ``D = 5``: 1,860-2,710).
CONTRAST_DISTANCE = 9.0

#: Default softmax temperature. ``Q`` is a sum of ``r_n u_n gamma ** d`` terms with ``sum r = 1``,
#: so action values are O(1) and differ between actions by O(0.1-1). ``eta = 0.1`` turns such
#: differences into log-odds of O(1-10): a peaked but not deterministic policy. With ``r`` on the
#: simplex, ``eta`` sets the overall scale of the reward; it is sampled by default, and this is
#: the value used when it is fixed (``sample_eta=False``) and the median of its prior.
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
      eta_log_std: Standard deviation of ``log eta`` under that prior. With the defaults, 95 % of
        the prior lies in ``eta`` of 0.014-0.7; a temperature below 1e-3 (a demonstrator who never
        errs between actions whose values differ by 1e-3) is 4.6 standard deviations out.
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
                raise InputError(f"Prior.{name} must be positive and finite, got {value}")
        if not math.isfinite(self.eta_log_mean):
            raise InputError(f"Prior.eta_log_mean must be finite, got {self.eta_log_mean}")


def sample_prior(key: jax.Array, prior: Prior, num_modules: int, num: int, dtype=None) -> Theta:
    """``num`` draws of ``theta`` from the prior: ``r (num, N)``, ``gamma (num, N)``, ``eta (num,)``.

    ``eta`` is drawn from its LogNormal; a caller that fixes ``eta`` ignores it.
    """
    dtype = dtype or jnp.zeros(()).dtype
    k_r, k_g, k_e = jax.random.split(key, 3)
    alpha = jnp.full((num_modules,), prior.alpha, dtype)
    r = jax.random.dirichlet(k_r, alpha, (num,), dtype)
    gamma = jax.random.beta(k_g, prior.gamma_a, prior.gamma_b, (num, num_modules), dtype)
    # Keep gamma inside the open interval in float32 (a Beta draw can round to exactly 0 or 1).
    tiny = jnp.finfo(dtype).eps
    gamma = jnp.clip(gamma, tiny, 1.0 - tiny)
    log_eta = prior.eta_log_mean + prior.eta_log_std * jax.random.normal(k_e, (num,), dtype)
    return {"r": r, "gamma": gamma, "eta": jnp.exp(log_eta)}


# --------------------------------------------------------------------------------------------
# Coordinates


def coordinates_of(position: Position) -> str:
    """``"contrast"`` or ``"logit"``: the coordinate system of a position (from its keys)."""
    if "log_contrast" in position:
        return "contrast"
    if "r_logits" in position:
        return "logit"
    raise InputError(
        "position: expected keys log_contrast, gamma_logit or r_logits, gamma_logit; got "
        f"{sorted(position)}"
    )


def _log_one_minus_exp(x: jax.Array) -> jax.Array:
    """``log(1 - exp(-x))`` for ``x > 0``, accurate at both ends."""
    return jnp.log(-jnp.expm1(-x))


class _Logs(NamedTuple):
    """Log-space parts of ``theta`` at a position, computed stably."""

    log_r: jax.Array  # (..., N)
    log_gamma: jax.Array  # (..., N), negative
    log_1m_gamma: jax.Array  # (..., N)
    log_eta: jax.Array  # (...)
    log_weights: jax.Array  # (..., N), log(r / eta)


def _logs(position: Position, eta: float) -> _Logs:
    if coordinates_of(position) == "contrast":
        z = position["gamma_logit"]
        log_gamma = jax.nn.log_sigmoid(z)
        log_w = position["log_contrast"] - _log_one_minus_exp(-CONTRAST_DISTANCE * log_gamma)
        log_s = jax.nn.logsumexp(log_w, axis=-1)
        return _Logs(
            log_r=log_w - log_s[..., None],
            log_gamma=log_gamma,
            log_1m_gamma=jax.nn.log_sigmoid(-z),
            log_eta=-log_s,
            log_weights=log_w,
        )
    logits = position["r_logits"]
    logits = jnp.concatenate([logits, jnp.zeros(logits.shape[:-1] + (1,), logits.dtype)], -1)
    z = position["gamma_logit"]
    log_r = jax.nn.log_softmax(logits, axis=-1)
    if "log_eta" in position:
        log_eta = position["log_eta"]
    else:
        log_eta = jnp.full(logits.shape[:-1], math.log(eta), logits.dtype)
    return _Logs(
        log_r=log_r,
        log_gamma=jax.nn.log_sigmoid(z),
        log_1m_gamma=jax.nn.log_sigmoid(-z),
        log_eta=log_eta,
        log_weights=log_r - log_eta[..., None],
    )


def _samples_eta(position: Position) -> bool:
    return "log_contrast" in position or "log_eta" in position


# The three public maps are jitted (``eta``, ``sample_eta`` and ``coordinates`` static): called
# from the host, each is one program per position's shapes instead of one per operation; called
# within a jitted function, it is traced into it as before.
@entry_point("eta")
def to_constrained(position: Position, eta: float = DEFAULT_ETA) -> Theta:
    """Maps an unconstrained position (either coordinate system) to ``{"r", "gamma", "eta"}``.

    Args:
      position: ``{"log_contrast": (N,), "gamma_logit": (N,)}`` or
        ``{"r_logits": (N-1,), "gamma_logit": (N,)[, "log_eta": ()]}``; leading batch axes allowed.
      eta: The temperature to use when ``position`` has no ``eta`` (logit coordinates without
        ``log_eta``).

    Returns:
      ``{"r": (N,) on the simplex, "gamma": (N,) in (0, 1), "eta": () > 0}``.
    """
    logs = _logs(position, eta)
    if _samples_eta(position):
        eta_value = jnp.exp(logs.log_eta)
    else:
        eta_value = jnp.full(logs.log_eta.shape, eta, logs.log_eta.dtype)
    return {"r": jnp.exp(logs.log_r), "gamma": jnp.exp(logs.log_gamma), "eta": eta_value}


@entry_point("sample_eta", "coordinates")
def to_unconstrained(
    theta: Theta, sample_eta: bool = False, *, coordinates: str = "logit"
) -> Position:
    """Inverse of :func:`to_constrained` (``r`` must be in the open simplex).

    Args:
      theta: ``{"r": (N,), "gamma": (N,), "eta": ()}``.
      sample_eta: Whether ``eta`` is part of the position (the contrast coordinates always hold
        it).
      coordinates: ``"logit"`` (default) or ``"contrast"`` (:data:`COORDINATES`).

    Returns:
      The unconstrained position.
    """
    if coordinates not in COORDINATES:
        raise InputError(f"coordinates must be one of {COORDINATES}, got {coordinates!r}")
    log_r = jnp.log(theta["r"])
    gamma = theta["gamma"]
    gamma_logit = jnp.log(gamma) - jnp.log1p(-gamma)
    if coordinates == "contrast":
        decay = -jnp.log(gamma)
        log_eta = jnp.asarray(jnp.log(theta["eta"]))[..., None]
        return {
            "log_contrast": log_r + _log_one_minus_exp(decay * CONTRAST_DISTANCE) - log_eta,
            "gamma_logit": gamma_logit,
        }
    position = {
        "r_logits": log_r[..., :-1] - log_r[..., -1:],
        "gamma_logit": gamma_logit,
    }
    if sample_eta:
        position["log_eta"] = jnp.log(theta["eta"])
    return position


def _log_jacobian(position: Position, logs: _Logs) -> jax.Array:
    sum_log_r = jnp.sum(logs.log_r, axis=-1)
    if coordinates_of(position) == "contrast":
        return logs.log_eta + sum_log_r + jnp.sum(logs.log_gamma + logs.log_1m_gamma, axis=-1)
    out = sum_log_r + jnp.sum(logs.log_gamma + logs.log_1m_gamma, axis=-1)
    if "log_eta" in position:
        out = out + position["log_eta"]
    return out


@entry_point()
def log_jacobian(position: Position) -> jax.Array:
    """``log |det d theta / d z|`` of :func:`to_constrained`, a scalar.

    ``theta`` is measured as ``(r_1..r_{N-1}, gamma_1..gamma_N[, eta])``. Logit coordinates: the
    simplex part is ``prod_{i=1}^{N} r_i``, the sigmoid part ``sum log gamma (1 - gamma)``, and
    ``eta = exp`` contributes ``log_eta``. Contrast coordinates: ``(log contrast, gamma_logit) ->
    (log w, gamma_logit)`` is triangular with a unit diagonal (``log w = log contrast -
    log(1 - gamma^D)``); ``w = r / eta`` maps to ``(r, eta)`` with ``|d w / d(r, 1/eta)| =
    eta^-(N-1)`` and ``|d(1/eta) / d eta| = eta^-2``, and ``log w`` to ``w`` contributes
    ``sum log w``: together ``log eta + sum log r``; the sigmoid contributes
    ``sum log gamma (1 - gamma)``.
    """
    return _log_jacobian(position, _logs(position, DEFAULT_ETA))


def _log_prior_constrained(prior: Prior, logs: _Logs, sample_eta: bool) -> jax.Array:
    """Normalised log prior density of ``theta`` in constrained coordinates."""
    n = logs.log_r.shape[-1]
    a, b, alpha = prior.gamma_a, prior.gamma_b, prior.alpha
    out = gammaln(n * alpha) - n * gammaln(alpha) + (alpha - 1.0) * jnp.sum(logs.log_r, -1)
    out = out + jnp.sum(
        (a - 1.0) * logs.log_gamma + (b - 1.0) * logs.log_1m_gamma - betaln(a, b), axis=-1
    )
    if sample_eta:
        y = logs.log_eta
        s = prior.eta_log_std
        out = (
            out - y - jnp.log(s * jnp.sqrt(2 * jnp.pi)) - 0.5 * ((y - prior.eta_log_mean) / s) ** 2
        )
    return out


def log_prior_fn(prior: Prior = Prior()) -> Callable[[Position], jax.Array]:
    """``f(position)``: log prior density of the *unconstrained* position (Jacobian included).

    Sampling this density and mapping through :func:`to_constrained` gives Dirichlet draws of
    ``r``, Beta draws of ``gamma`` and LogNormal draws of ``eta``, in either coordinate system.
    """

    def log_prior(position: Position) -> jax.Array:
        logs = _logs(position, prior.eta)
        out = _log_prior_constrained(prior, logs, _samples_eta(position))
        return out + _log_jacobian(position, logs)

    return log_prior


@dataclass(frozen=True)
class LogPosterior:
    """``f(position, design)``: the unnormalised log posterior, with the design an argument.

    A frozen dataclass, so that two of them with the same prior compare equal and share the
    compiled sampler (``inference.nuts`` takes the log-density as a static argument of its
    programs); the design is traced, so one compiled sampler serves every design of one shape.

    Attributes:
      prior: The prior; ``prior.eta`` is used when the position holds no ``eta``.
      jacobian: Include the log-Jacobian (True for sampling; False gives the constrained-space
        posterior density, whose maximum is the usual MAP estimate).
    """

    prior: Prior = Prior()
    jacobian: bool = True

    def __call__(self, position: Position, design: Design) -> jax.Array:
        logs = _logs(position, self.prior.eta)
        weights = jnp.exp(logs.log_weights)
        out = log_likelihood_from_weights(weights, logs.log_gamma, design)
        out = out + _log_prior_constrained(self.prior, logs, _samples_eta(position))
        if self.jacobian:
            out = out + _log_jacobian(position, logs)
        return out


def log_posterior_fn(
    design: Design | None = None, prior: Prior = Prior(), *, jacobian: bool = True
) -> Callable:
    """``f(position)``: unnormalised log posterior on unconstrained coordinates.

    Args:
      design: From :func:`excavator_jax.irl.likelihood.design_tensor`. ``None`` returns the
        :class:`LogPosterior` ``f(position, design)`` instead, with the design an argument.
      prior: The prior; ``prior.eta`` is used when the position has no ``eta``.
      jacobian: Include the log-Jacobian (True for sampling; False gives the constrained-space
        posterior density, whose maximum is the usual MAP estimate).

    Returns:
      A pure, unjitted function of the position (and the design) returning a scalar.
    """
    log_posterior = LogPosterior(prior, jacobian)
    if design is None:
        return log_posterior
    return lambda position: log_posterior(position, design)
