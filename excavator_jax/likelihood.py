"""The modular-IRL likelihood on a feature tensor.

Each module ``n`` has a weight ``r_n`` (``r`` on the simplex), a unit reward ``u_n`` and a discount
``gamma_n`` in ``(0, 1)``. With ``d_{n,o}(s, a)`` the module's distance to its object ``o`` after
action ``a``::

    Q(s, a)       = sum_n r_n u_n sum_o gamma_n ** d_{n,o}(s, a)
    pi(a | s)     = softmax over the allowed actions of Q(s, a) / eta
    log L(theta)  = sum_t log pi(a_t | s_t)

The features do not depend on ``theta``, so :func:`design_tensor` lays them out once, module-major
(``(N, M, A, O)``), and the log-density is a handful of dense ops: ``gamma ** d`` as
``exp(d * log gamma)``, one contraction, a hand-written masked log-sum-exp, and a one-hot dot
instead of a gather. Masked actions enter as a large negative finite number, never ``-inf``, so
neither the value nor the gradient can become ``NaN``.

All validation happens here, on concrete arrays, before anything is traced: a bad dataset or a
parameter outside its domain raises ``ValueError`` naming what is wrong instead of producing a
silent ``NaN`` likelihood.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.dataset import DISTANCES, OBJECTS, FeatureDataset
from excavator_jax.modules import Module, default_modules

__all__ = [
    "Design",
    "LeanDesign",
    "design_tensor",
    "lean_design",
    "log_likelihood_fn",
    "log_likelihood_from_log_gamma",
    "log_policy",
    "make_log_likelihood",
    "q_values",
    "validate_params",
]

Params = dict[str, jax.Array]

#: Stand-in for ``-inf`` on masked actions: far below any ``Q / eta`` yet finite, so that
#: ``exp(_MASKED - max)`` is exactly 0 and no ``inf * 0`` can appear in a gradient.
_MASKED = -1e30

#: Tolerance on ``sum(r) == 1`` when validating concrete parameters (float32 round-off).
_SIMPLEX_ATOL = 1e-4


class Design(NamedTuple):
    """The module-major design tensor the likelihood runs on.

    ``M`` is the number of valid (non-padding) timesteps, flattened episode-major; ``N`` the number
    of modules; ``A`` the number of actions; ``O`` the largest number of objects of any module.

    Attributes:
      dist: ``(N, M, A, O)`` float32 (float64 under x64). Distance of module ``n`` to its object
        ``o`` after action ``a`` (metres or decisions, per the module's ``distance``). Padding
        objects and disallowed actions hold 0.
      obj_weight: ``(N, O)`` float. 1 for a real object of the module, 0 for padding.
      unit_reward: ``(N,)`` float. ``u_n`` of each module.
      mask: ``(M, A)`` bool. Allowed actions.
      actions_onehot: ``(M, A)`` float. One-hot demonstrated action.
    """

    dist: jax.Array
    obj_weight: jax.Array
    unit_reward: jax.Array
    mask: jax.Array
    actions_onehot: jax.Array


def _check_dataset(dataset: FeatureDataset) -> tuple[np.ndarray, ...]:
    """Concrete numpy views of the dataset after shape and content checks."""
    spatial = np.asarray(dataset.spatial)
    temporal = np.asarray(dataset.temporal)
    mask = np.asarray(dataset.mask)
    actions = np.asarray(dataset.actions)
    valid = np.asarray(dataset.valid)
    if spatial.ndim != 4:
        raise ValueError(f"spatial must have shape (E, T, A, K), got {spatial.shape}")
    e, t, a, k = spatial.shape
    if k != len(OBJECTS):
        raise ValueError(f"spatial has K={k} objects, expected {len(OBJECTS)} ({OBJECTS})")
    expected = {
        "temporal": (temporal, (e, t, a, k)),
        "mask": (mask, (e, t, a)),
        "actions": (actions, (e, t)),
        "valid": (valid, (e, t)),
    }
    for name, (arr, shape) in expected.items():
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape} to match spatial, got {arr.shape}")
    if not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"actions must be integers, got dtype {actions.dtype}")
    mask = mask.astype(bool)
    valid = valid.astype(bool)
    if not valid.any():
        raise ValueError("valid is False everywhere: the dataset has no timesteps")
    return spatial, temporal, mask, actions, valid


def _first(where: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(where)[0])


def design_tensor(dataset: FeatureDataset, modules: Sequence[Module] | None = None) -> Design:
    """Lays a feature dataset out for the likelihood, checking it on the way.

    Runs on the host with concrete arrays (call it outside ``jit``). Padding timesteps are dropped.

    Args:
      dataset: Features of shapes ``(E, T, A, K)``, masks ``(E, T, A)``, actions and valid flags
        ``(E, T)``; see :class:`excavator_jax.dataset.FeatureDataset`.
      modules: The modules of the reward; :func:`excavator_jax.modules.default_modules` if None.

    Returns:
      The :class:`Design` with ``M`` = number of valid timesteps.

    Raises:
      ValueError: On mismatched shapes; a NaN, infinite or negative distance of a module at an
        allowed action of a valid timestep (naming episode, timestep, action and object); a valid
        timestep whose actions are all masked (naming episode and timestep); a demonstrated action
        out of range or forbidden by its mask (naming episode, timestep and action); no modules.
    """
    modules = tuple(default_modules() if modules is None else modules)
    if not modules:
        raise ValueError("modules is empty: the reward needs at least one module")
    for m in modules:
        if not isinstance(m, Module):
            raise TypeError(f"modules must hold Module instances, got {m!r}")
    spatial, temporal, mask, actions, valid = _check_dataset(dataset)
    num_actions = mask.shape[-1]

    out_of_range = valid & ((actions < 0) | (actions >= num_actions))
    if out_of_range.any():
        e, t = _first(out_of_range)
        raise ValueError(
            f"demonstrated action {int(actions[e, t])} at episode {e}, timestep {t} is out of "
            f"range [0, {num_actions})"
        )
    none_allowed = valid & ~mask.any(axis=-1)
    if none_allowed.any():
        e, t = _first(none_allowed)
        raise ValueError(f"episode {e}, timestep {t} is valid but all of its actions are masked")
    safe_actions = np.clip(actions, 0, num_actions - 1)
    chosen_allowed = np.take_along_axis(mask, safe_actions[..., None], axis=-1)[..., 0]
    forbidden = valid & ~chosen_allowed
    if forbidden.any():
        e, t = _first(forbidden)
        raise ValueError(
            f"demonstrated action {int(actions[e, t])} at episode {e}, timestep {t} is forbidden "
            "by its mask"
        )

    features = {"spatial": spatial, "temporal": temporal}
    checked = valid[..., None] & mask  # (E, T, A): where distances enter the likelihood
    max_objects = max(len(m.objects) for m in modules)
    m_valid = int(valid.sum())
    dist = np.zeros((len(modules), m_valid, num_actions, max_objects), np.float64)
    obj_weight = np.zeros((len(modules), max_objects), np.float64)
    for n, module in enumerate(modules):
        assert module.distance in DISTANCES
        feat = features[module.distance]
        for o, (obj, k) in enumerate(zip(module.objects, module.object_indices, strict=True)):
            d = feat[..., k].astype(np.float64)  # (E, T, A)
            bad = checked & ~np.isfinite(d)
            if bad.any():
                e, t, a = _first(bad)
                raise ValueError(
                    f"{module.distance} distance to {obj!r} is {d[e, t, a]} at episode {e}, "
                    f"timestep {t}, action {a} (module {module.name!r}); features must be finite"
                )
            negative = checked & (d < 0)
            if negative.any():
                e, t, a = _first(negative)
                raise ValueError(
                    f"{module.distance} distance to {obj!r} is negative ({d[e, t, a]}) at episode "
                    f"{e}, timestep {t}, action {a} (module {module.name!r})"
                )
            dist[n, :, :, o] = np.where(checked, d, 0.0)[valid]
            obj_weight[n, o] = 1.0
    onehot = np.eye(num_actions)[safe_actions[valid]]
    return Design(
        dist=jnp.asarray(dist),
        obj_weight=jnp.asarray(obj_weight),
        unit_reward=jnp.asarray(np.asarray([m.unit_reward for m in modules], np.float64)),
        mask=jnp.asarray(mask[valid]),
        actions_onehot=jnp.asarray(onehot),
    )


def _q_from_log_gamma(
    r: jax.Array,
    log_gamma: jax.Array,
    dist: jax.Array,
    weights: jax.Array,
    unit_rewards: jax.Array,
) -> jax.Array:
    """``Q`` of shape ``(M, A)`` from ``log gamma``; ``gamma ** d`` as ``exp(d log gamma)``."""
    discounted = jnp.exp(dist * log_gamma[:, None, None, None])  # (N, M, A, O)
    coeff = (r * unit_rewards)[:, None] * weights  # (N, O)
    return jnp.einsum("nmao,no->ma", discounted, coeff)


def q_values(
    params: Params, dist: jax.Array, weights: jax.Array, unit_rewards: jax.Array
) -> jax.Array:
    """Action values of the modular reward.

    Args:
      params: ``{"r": (N,), "gamma": (N,), ...}`` in constrained space; other keys are ignored.
      dist: ``(N, M, A, O)`` distances, as in :attr:`Design.dist`.
      weights: ``(N, O)`` 0/1 object weights, as in :attr:`Design.obj_weight`.
      unit_rewards: ``(N,)`` unit rewards ``u_n``.

    Returns:
      ``(M, A)`` ``Q(s, a) = sum_n r_n u_n sum_o gamma_n ** d``, dimensionless.
    """
    return _q_from_log_gamma(params["r"], jnp.log(params["gamma"]), dist, weights, unit_rewards)


class LeanDesign(NamedTuple):
    """The design relaid out for the hot path: one row per real object, timesteps last.

    Built once on the host by :func:`lean_design`. Timesteps on the last (fastest) axis keep every
    op a long vectorised loop; dropping padding objects and unrolling the short sum over objects
    avoids a small-dimension contraction. On a 2-core CPU this is 2-4x faster per gradient than
    evaluating the ``(N, M, A, O)`` layout directly.

    Attributes:
      dist: ``(P, A, M)`` distances of the ``P`` real (module, object) pairs.
      owner: ``P`` ints, the module of each pair.
      unit_reward: ``(N,)`` unit rewards.
      bias: ``(A, M)`` 0 on allowed actions, a large negative finite number on masked ones.
      actions_onehot: ``(A, M)`` one-hot demonstrated actions.
    """

    dist: jax.Array
    owner: tuple[int, ...]
    unit_reward: jax.Array
    bias: jax.Array
    actions_onehot: jax.Array


def lean_design(design: Design) -> LeanDesign:
    """Relays a :class:`Design` out as a :class:`LeanDesign` (host-side, outside ``jit``)."""
    dist = np.asarray(design.dist)  # (N, M, A, O)
    weight = np.asarray(design.obj_weight)  # (N, O)
    pairs = [(n, o) for n in range(weight.shape[0]) for o in range(weight.shape[1]) if weight[n, o]]
    dtype = design.dist.dtype
    mask = np.asarray(design.mask).T
    return LeanDesign(
        dist=jnp.asarray(np.stack([dist[n, :, :, o].T for n, o in pairs]), dtype),
        owner=tuple(n for n, _ in pairs),
        unit_reward=design.unit_reward,
        bias=jnp.asarray(np.where(mask, 0.0, _MASKED), dtype),
        actions_onehot=jnp.asarray(np.asarray(design.actions_onehot).T, dtype),
    )


def _log_sum_exp_allowed(z: jax.Array, bias: jax.Array, axis: int) -> jax.Array:
    """Log-sum-exp of ``z`` over allowed actions, written out by hand.

    ``bias`` is 0 on allowed and ``_MASKED`` on masked actions, so ``exp(z + bias - max)`` is
    exactly 0 on masked ones, and so is its derivative: they drop out without ``inf * 0``.
    """
    zm = z + bias
    zmax = jax.lax.stop_gradient(jnp.max(zm, axis=axis, keepdims=True))
    return jnp.squeeze(zmax, axis) + jnp.log(jnp.sum(jnp.exp(zm - zmax), axis=axis))


def log_policy(params: Params, design: Design) -> jax.Array:
    """Log-probabilities of the modular softmax policy.

    Args:
      params: ``{"r": (N,), "gamma": (N,), "eta": ()}`` in constrained space.
      design: From :func:`design_tensor`.

    Returns:
      ``(M, A)`` ``log pi(a | s_m)``: log-softmax of ``Q / eta`` over the allowed actions, ``-inf``
      on masked actions (rows sum to 1 in probability over the allowed ones).
    """
    q = q_values(params, design.dist, design.obj_weight, design.unit_reward)
    z = q / params["eta"]
    bias = jnp.where(design.mask, 0.0, _MASKED).astype(z.dtype)
    logp = z - _log_sum_exp_allowed(z, bias, axis=-1)[:, None]
    return jnp.where(design.mask, logp, -jnp.inf)


def log_likelihood_from_log_gamma(
    r: jax.Array, log_gamma: jax.Array, eta: jax.Array, lean: LeanDesign
) -> jax.Array:
    """The log-likelihood with ``log gamma`` as input: the lean path used by inference.

    Taking ``log gamma`` directly (e.g. ``jax.nn.log_sigmoid`` of an unconstrained coordinate)
    avoids ``log(sigmoid(z))``, which loses precision for ``gamma`` near 1.

    Args:
      r: ``(N,)`` module weights on the simplex.
      log_gamma: ``(N,)`` log discounts, negative.
      eta: ``()`` softmax temperature, positive.
      lean: From :func:`lean_design`.

    Returns:
      ``()`` ``sum_m log pi(a_m | s_m)``.
    """
    coeff = r * lean.unit_reward  # (N,)
    q = 0.0
    for p, n in enumerate(lean.owner):  # a handful of (module, object) pairs: unrolled
        q = q + coeff[n] * jnp.exp(lean.dist[p] * log_gamma[n])  # (A, M)
    z = q / eta
    # The demonstrated action is always allowed, so the one-hot never meets a masked entry.
    return jnp.sum(lean.actions_onehot * z) - jnp.sum(_log_sum_exp_allowed(z, lean.bias, axis=0))


def _is_concrete(tree: Any) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


def validate_params(params: Params, num_modules: int) -> None:
    """Checks constrained parameters against their domain.

    ``r`` may sit on the closed simplex (corners included: the likelihood is defined there);
    ``gamma`` must lie in the open interval ``(0, 1)``; ``eta`` must be positive and finite.

    Args:
      params: ``{"r": (N,), "gamma": (N,), "eta": ()}``, concrete arrays.
      num_modules: ``N``.

    Raises:
      ValueError: Naming the offending parameter.
    """
    if not isinstance(params, dict):
        raise TypeError(f"params must be a dict with keys r, gamma, eta, got {type(params)}")
    missing = [k for k in ("r", "gamma", "eta") if k not in params]
    if missing:
        raise ValueError(f"params is missing {missing}; expected keys r, gamma, eta")
    r = np.asarray(params["r"], dtype=np.float64)
    gamma = np.asarray(params["gamma"], dtype=np.float64)
    eta = np.asarray(params["eta"], dtype=np.float64)
    if r.shape != (num_modules,):
        raise ValueError(
            f"params['r'] must have shape ({num_modules},) (one per module), got {r.shape}"
        )
    if gamma.shape != (num_modules,):
        raise ValueError(
            f"params['gamma'] must have shape ({num_modules},) (one per module), got {gamma.shape}"
        )
    if eta.shape != ():
        raise ValueError(f"params['eta'] must be a scalar, got shape {eta.shape}")
    if not np.all(np.isfinite(r)) or np.any(r < 0) or np.any(r > 1):
        raise ValueError(f"params['r'] must lie in [0, 1], got {r}")
    if abs(r.sum() - 1.0) > _SIMPLEX_ATOL:
        raise ValueError(f"params['r'] must lie on the simplex (sum to 1), got sum {r.sum()}")
    if not np.all(np.isfinite(gamma)) or np.any(gamma <= 0) or np.any(gamma >= 1):
        raise ValueError(f"params['gamma'] must lie in the open interval (0, 1), got {gamma}")
    if not np.isfinite(eta) or eta <= 0:
        raise ValueError(f"params['eta'] must be positive and finite, got {eta}")


def log_likelihood_fn(design: Design) -> Callable[[Params], jax.Array]:
    """Builds ``f(params) -> log L``.

    The returned function is pure and not jitted; wrap it in ``jax.jit`` / ``jax.grad`` as needed.
    Called with concrete parameters it validates them first (:func:`validate_params`); under a
    transformation (tracers) the check is skipped, since values are unknown at trace time.

    Args:
      design: From :func:`design_tensor`.

    Returns:
      ``f(params)`` with ``params = {"r": (N,), "gamma": (N,), "eta": ()}`` in constrained space,
      returning ``()`` ``sum_t log pi(a_t | s_t)`` over the valid timesteps.
    """
    num_modules = design.dist.shape[0]
    lean = lean_design(design)

    def log_likelihood(params: Params) -> jax.Array:
        if _is_concrete(params):
            validate_params(params, num_modules)
        return log_likelihood_from_log_gamma(
            params["r"], jnp.log(params["gamma"]), params["eta"], lean
        )

    return log_likelihood


def make_log_likelihood(
    dataset_or_demos: Any, modules: Sequence[Module] | None = None
) -> Callable[[Params], jax.Array]:
    """The log-likelihood of demonstrations, from features or from raw demonstrations.

    Args:
      dataset_or_demos: A :class:`FeatureDataset`, or anything
        ``excavator_jax.features.features_of_demos`` turns into one (imported lazily, so this
        module does not depend on the simulator).
      modules: The modules of the reward; the paper's two if None.

    Returns:
      ``f(params) -> ()`` as from :func:`log_likelihood_fn`.
    """
    if isinstance(dataset_or_demos, FeatureDataset):
        dataset = dataset_or_demos
    else:
        from excavator_jax.features import features_of_demos

        dataset = features_of_demos(dataset_or_demos)
    return log_likelihood_fn(design_tensor(dataset, modules))
