"""The posterior's coordinates and densities: priors, bijections, log-Jacobians.

NUTS runs on an unconstrained position, a dict of arrays:

* ``r_logits`` ``(N-1,)``: ``r = softmax([r_logits, 0])``, a bijection onto the open simplex;
* ``gamma_logit`` ``(N,)``: ``gamma = sigmoid(gamma_logit)``;
* ``log_eta`` ``()``: ``eta = exp(log_eta)``, present only when ``eta`` is sampled.

The log-density on these coordinates is ``log L + log p(theta) + log |d theta / d z|``. The
log-Jacobian of the simplex map is ``sum_i log r_i`` (all ``N`` weights), of the sigmoid
``log gamma + log(1 - gamma)``, of the exponential ``log eta``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax.scipy.special import betaln, gammaln

from excavator_jax.errors import InputError
from excavator_jax.likelihood import Design, log_likelihood_from_log_gamma

__all__ = [
    "DEFAULT_ETA",
    "Params",
    "Position",
    "Prior",
    "log_jacobian",
    "log_posterior_fn",
    "log_prior_fn",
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
                raise InputError(f"Prior.{name} must be positive and finite, got {value}")
        if not math.isfinite(self.eta_log_mean):
            raise InputError(f"Prior.eta_log_mean must be finite, got {self.eta_log_mean}")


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

    def log_posterior(position: Position) -> jax.Array:
        log_r, log_g, log_1mg = _log_parts(position)
        if "log_eta" in position:
            eta = jnp.exp(position["log_eta"])
        else:
            eta = jnp.asarray(prior.eta, design.dist.dtype)
        out = log_likelihood_from_log_gamma(jnp.exp(log_r), log_g, eta, design)
        out = out + _log_prior_constrained(prior, position, log_r, log_g, log_1mg)
        if jacobian:
            out = out + jnp.sum(log_r) + jnp.sum(log_g + log_1mg)
            if "log_eta" in position:
                out = out + position["log_eta"]
        return out

    return log_posterior
