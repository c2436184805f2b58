"""Per-chain warm-ups of NUTS: from a start to a tuned step size and mass matrix.

* :func:`laplace_warmup` (the library's default): L-BFGS to the chain's nearest mode, the Laplace
  approximation's covariance there as the first metric, then a short window adaptation;
* :func:`window_warmup`: BlackJAX's Stan-style ``window_adaptation`` from the start itself.

Each returns ``f(key, position, num_steps) -> (state, parameters, warmup_steps)`` for one chain,
with ``parameters = {"step_size", "inverse_mass_matrix"}`` for ``blackjax.nuts`` and
``warmup_steps`` the leapfrog steps (gradient evaluations) the warm-up's NUTS iterations took.
The Laplace warm-up's length is traced (at most ``capacity`` iterations), so warm-ups that
differ only in their lengths run one compiled program; iteration ``i`` draws with
``jax.random.split(key, capacity)[i]``, the key ``jax.random.split(key, num_steps)[i]`` would
give (JAX's partitionable threefry: the first rows of a split do not depend on how many follow).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import blackjax
import jax
import jax.numpy as jnp
import optax
from blackjax.adaptation.base import get_filter_adapt_info_fn
from blackjax.adaptation.mass_matrix import mass_matrix_adaptation
from blackjax.adaptation.step_size import dual_averaging_adaptation
from blackjax.mcmc.integrators import velocity_verlet
from jax.flatten_util import ravel_pytree

from excavator_jax.irl.inference.posterior import Position

__all__ = ["find_mode", "laplace_metric", "laplace_warmup", "window_warmup"]

#: Stan's regularisation of an estimated covariance, in pseudo-draws: here of the previous metric.
_SHRINKAGE = 5.0


def find_mode(logdensity: Callable, position: Position, steps: int):
    """``steps`` iterations of L-BFGS uphill from ``position`` (the start itself if that ends
    lower, or not finite)."""
    flat, unravel = ravel_pytree(position)

    def loss(x):
        return -logdensity(unravel(x))

    optimizer = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    def body(carry, _):
        x, state = carry
        value, grad = value_and_grad(x, state=state)
        updates, state = optimizer.update(grad, state, x, value=value, grad=grad, value_fn=loss)
        return (optax.apply_updates(x, updates), state), None

    (x, _), _ = jax.lax.scan(body, (flat, optimizer.init(flat)), None, length=steps)
    better = jnp.all(jnp.isfinite(x)) & (loss(x) <= loss(flat))
    return jnp.where(better, x, flat), loss, unravel


def laplace_metric(loss: Callable, x: jax.Array, dense: bool) -> jax.Array:
    """Inverse Hessian of ``loss`` at ``x`` (the Laplace covariance), identity if not positive."""
    hessian = jax.hessian(loss)(x)
    values, vectors = jnp.linalg.eigh(0.5 * (hessian + hessian.T))
    positive = jnp.all(values > 0) & jnp.all(jnp.isfinite(values))
    covariance = (vectors / jnp.where(positive, values, 1.0)) @ vectors.T
    covariance = jnp.where(positive, covariance, jnp.eye(x.size, dtype=x.dtype))
    return covariance if dense else jnp.diag(covariance)


class _LaplaceCarry(NamedTuple):
    """The Laplace warm-up's loop state.

    Attributes:
      state: the chain's NUTS state.
      dual_averaging: the step size's dual-averaging state.
      welford: the Welford state of the middle window's draws (their covariance).
      imm: the inverse mass matrix the chain moves with now.
      steps: integrator steps so far, int32.
    """

    state: Any
    dual_averaging: Any
    welford: Any
    imm: jax.Array
    steps: jax.Array


def laplace_warmup(
    logdensity, capacity, mode_steps, dense, target_acceptance, integrator=velocity_verlet
):
    """``f(key, position, num_steps) -> (state, parameters, warmup_steps)``: the ``"laplace"``
    warm-up, ``num_steps`` (traced, at most ``capacity``) iterations.

    One loop over the three windows (one NUTS kernel to trace): the step size adapts throughout
    by dual averaging; draws of the middle window feed a Welford covariance, shrunk towards the
    Laplace metric, which becomes the metric of the last window, where dual averaging restarts.
    Under 20 iterations, all of them adapt the step size alone.
    """
    kernel = blackjax.nuts.build_kernel(integrator)
    da_init, da_update, da_final = dual_averaging_adaptation(target_acceptance)
    mm_init, mm_update, mm_final = mass_matrix_adaptation(
        not dense, imm_shrinkage_to_previous=_SHRINKAGE
    )

    def warmup(key, position, num_steps):
        short = num_steps < 20
        fast = jnp.where(short, num_steps, num_steps // 4)
        slow_end = jnp.where(short, fast, fast + num_steps // 2)
        keys = jax.random.split(key, capacity)
        flat = ravel_pytree(position)[0]
        if mode_steps > 0:
            x, loss, unravel = find_mode(logdensity, position, mode_steps)
            imm = laplace_metric(loss, x, dense)
            position = unravel(x)
        else:
            imm = jnp.eye(flat.size, dtype=flat.dtype) if dense else jnp.ones_like(flat)
        mm = mm_init(flat.size)._replace(inverse_mass_matrix=imm)

        def body(i, carry: _LaplaceCarry) -> _LaplaceCarry:
            state, da, mm, imm, steps = carry
            state, info = kernel(keys[i], state, logdensity, jnp.exp(da.log_step_size), imm)
            da = da_update(da, info.acceptance_rate)
            slow = (i >= fast) & (i < slow_end)
            mm = jax.tree.map(
                lambda new, old: jnp.where(slow, new, old),
                mm_update(mm, ravel_pytree(state.position)[0]),
                mm,
            )
            # The end of the middle window: its covariance becomes the metric.
            switch = i == slow_end - 1
            imm = jnp.where(switch, mm_final(mm).inverse_mass_matrix, imm)
            da = jax.tree.map(
                lambda new, old: jnp.where(switch, new, old), da_init(da_final(da)), da
            )
            return _LaplaceCarry(state, da, mm, imm, steps + info.num_integration_steps)

        state = blackjax.nuts.init(position, logdensity)
        carry = _LaplaceCarry(state, da_init(1.0), mm, imm, jnp.zeros((), jnp.int32))
        out = jax.lax.fori_loop(0, num_steps, body, carry)
        parameters = {"step_size": da_final(out.dual_averaging), "inverse_mass_matrix": out.imm}
        return out.state, parameters, out.steps

    return warmup


def window_warmup(logdensity, num_steps, dense, target_acceptance, integrator=velocity_verlet):
    """``f(key, position, num_steps) -> (state, parameters, warmup_steps)``: BlackJAX's window
    adaptation, ``num_steps`` iterations (static here: its windows are laid out in Python)."""

    def warmup(key, position, _):
        adaptation = blackjax.window_adaptation(
            blackjax.nuts,
            logdensity,
            is_mass_matrix_diagonal=not dense,
            target_acceptance_rate=target_acceptance,
            integrator=integrator,
            adaptation_info_fn=get_filter_adapt_info_fn(info_keys={"num_integration_steps"}),
        )
        (state, parameters), info = adaptation.run(key, position, num_steps=num_steps)
        return state, parameters, jnp.sum(info.info.num_integration_steps)

    return warmup
