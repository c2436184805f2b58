"""The modular-IRL likelihood on a feature tensor.

Each module ``n`` has a weight ``r_n`` (``r`` on the simplex), a unit reward ``u_n`` and a discount
``gamma_n`` in ``(0, 1)``. With ``d_{n,o}(s, a)`` the module's distance to its object ``o`` after
action ``a``::

    Q(s, a)       = sum_n r_n u_n sum_o gamma_n ** d_{n,o}(s, a)
    pi(a | s)     = softmax over the allowed actions of Q(s, a) / eta
    log L(theta)  = sum_t log pi(a_t | s_t)

:func:`q_values` is the library's one implementation of ``Q``: the likelihood, the IRL agent
(``agents.modular``) and the scene-gradient study (``irl.features``) all call it. It runs on
distances laid out by (module, object) *pair*: :func:`pair_distances` picks each module's distance
to each of its objects from the lookahead features, so ``Q`` is a short unrolled sum of
``r u exp(d log gamma)`` terms with no padding objects.

The features do not depend on ``theta``, so :func:`design_tensor` lays a dataset out once, pairs
first and timesteps last (``(P, A, M)``), and the log-density is a handful of dense ops:
``gamma ** d`` as ``exp(d * log gamma)``, a hand-written masked log-sum-exp, and a one-hot dot
instead of a gather. Masked actions enter as :data:`MASKED_LOGIT`, a large negative finite number,
never ``-inf``, so neither the value nor the gradient can become ``NaN``.

All validation happens here, on concrete arrays, before anything is traced: a bad dataset or a
parameter outside its domain raises ``InputError`` naming what is wrong, not a silent ``NaN``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from excavator_jax.core.errors import InputError
from excavator_jax.core.host import to_device
from excavator_jax.irl.dataset import OBJECTS, FeatureDataset
from excavator_jax.irl.modules import Module, default_modules

__all__ = [
    "MASKED_LOGIT",
    "Design",
    "design_tensor",
    "log_likelihood_fn",
    "log_likelihood_from_log_gamma",
    "log_likelihood_from_weights",
    "log_policy",
    "make_log_likelihood",
    "masked_log_softmax",
    "masked_logits",
    "pad_design",
    "pad_to_bucket",
    "pair_distances",
    "pair_owners",
    "q_values",
    "validate_theta",
]

Theta = dict[str, jax.Array]

#: The logit of an action the mask forbids, everywhere in the library (likelihood, agents, BC):
#: far below any allowed logit yet finite, so that ``exp(MASKED_LOGIT - max)`` is exactly 0 in
#: float32 and no ``inf * 0`` can appear in a gradient.
MASKED_LOGIT = -1e30

#: Tolerance on ``sum(r) == 1`` when validating concrete parameters (float32 round-off).
_SIMPLEX_ATOL = 1e-4


def pair_owners(modules: Sequence[Module]) -> tuple[int, ...]:
    """The module of each (module, object) pair, in the order of :func:`pair_distances`."""
    return tuple(n for n, m in enumerate(modules) for _ in m.objects)


def pair_distances(modules: Sequence[Module], spatial, temporal, path=None):
    """Each module's distance to each of its objects, stacked over (module, object) pairs.

    Works on numpy and JAX arrays alike (it only indexes and stacks).

    Args:
      modules: the ``N`` modules.
      spatial, temporal: ``(..., A, K)`` lookahead features (``K = len(OBJECTS)``), metres and
        decisions.
      path: ``(..., A)`` the dump area's path distance, decisions (``irl.path``); needed only by
        a module of the ``"path"`` distance.

    Returns:
      ``(P, ..., A)`` with ``P`` the total number of objects over the modules, in module order.
    """
    xp = jnp if isinstance(spatial, jax.Array) else np
    return xp.stack(
        [_distance(m, k, spatial, temporal, path) for m in modules for k in m.object_indices],
        axis=0,
    )


def _distance(module: Module, k: int, spatial, temporal, path):
    """``module``'s distance to object ``k``, ``(..., A)``, from the features."""
    if module.distance != "path":
        return (spatial if module.distance == "spatial" else temporal)[..., k]
    if path is None:  # the dump area's only (dataset.DISTANCE_OBJECTS)
        raise InputError(f"module {module.name!r} reads the path distance; the features lack it")
    return path


def q_values(
    r: jax.Array,
    log_gamma: jax.Array,
    dist: jax.Array,
    owner: Sequence[int],
    unit_reward: jax.Array,
) -> jax.Array:
    """Action values of the modular reward, the one implementation of ``Q`` in the library.

    Args:
      r: ``(N,)`` module weights on the simplex.
      log_gamma: ``(N,)`` log discounts (negative); taking ``log gamma`` directly (e.g.
        ``jax.nn.log_sigmoid`` of an unconstrained coordinate) keeps precision for ``gamma``
        near 1.
      dist: ``(P, ...)`` distances of the (module, object) pairs, from :func:`pair_distances`.
      owner: ``P`` ints, the module of each pair (:func:`pair_owners`); static.
      unit_reward: ``(N,)`` unit rewards ``u_n``.

    Returns:
      ``(...)`` ``Q = sum_p r_{n(p)} u_{n(p)} gamma_{n(p)} ** d_p``, dimensionless.
    """
    coeff = r * unit_reward  # (N,)
    q = jnp.zeros(dist.shape[1:], dist.dtype)
    for p, n in enumerate(owner):  # a handful of pairs: unrolled
        q = q + coeff[n] * jnp.exp(dist[p] * log_gamma[n])
    return q


def masked_logits(logits: jax.Array, allowed: jax.Array) -> jax.Array:
    """``logits`` with :data:`MASKED_LOGIT` where ``allowed`` is False."""
    return jnp.where(allowed, logits, jnp.asarray(MASKED_LOGIT, logits.dtype))


def _log_sum_exp_allowed(z: jax.Array, bias: jax.Array, axis: int) -> jax.Array:
    """Log-sum-exp of ``z`` over allowed actions, written out by hand.

    ``bias`` is 0 on allowed and ``MASKED_LOGIT`` on masked actions, so ``exp(z + bias - max)`` is
    exactly 0 on masked ones, and so is its derivative: they drop out without ``inf * 0``.
    """
    zm = z + bias
    zmax = jax.lax.stop_gradient(jnp.max(zm, axis=axis, keepdims=True))
    return jnp.squeeze(zmax, axis) + jnp.log(jnp.sum(jnp.exp(zm - zmax), axis=axis))


def masked_log_softmax(logits: jax.Array, mask: jax.Array, axis: int = -1) -> jax.Array:
    """Log-softmax of ``logits`` over the allowed actions (``mask`` True) along ``axis``.

    Allowed entries sum to 1 in probability; masked entries are about ``MASKED_LOGIT`` (finite).
    """
    bias = jnp.where(mask, 0.0, MASKED_LOGIT).astype(logits.dtype)
    return logits + bias - jnp.expand_dims(_log_sum_exp_allowed(logits, bias, axis), axis)


@struct.dataclass
class Design:
    """A feature dataset laid out for the likelihood: pairs first, timesteps last.

    ``P`` is the number of (module, object) pairs, ``A`` the number of actions and ``M`` the
    number of valid (non-padding) timesteps, flattened episode-major. Timesteps on the last
    (fastest) axis keep every op one long vectorised loop.

    Attributes:
      dist: ``(P, A, M)`` float32 (float64 under x64). Distance of each pair after action ``a``
        (metres or decisions, per the module's ``distance``); 0 on disallowed actions.
      owner: ``P`` ints, the module of each pair (static: not a leaf of the pytree, so a
        design passed through ``jit`` keeps it concrete).
      unit_reward: ``(N,)`` ``u_n`` of each module.
      bias: ``(A, M)`` 0 on allowed actions, :data:`MASKED_LOGIT` on masked ones.
      actions_onehot: ``(A, M)`` one-hot demonstrated actions.
    """

    dist: jax.Array
    owner: tuple[int, ...] = struct.field(pytree_node=False)
    unit_reward: jax.Array
    bias: jax.Array
    actions_onehot: jax.Array

    @property
    def allowed(self) -> jax.Array:
        """``(M, A)`` bool, the allowed actions."""
        return (self.bias == 0).T

    @property
    def num_modules(self) -> int:
        return int(self.unit_reward.shape[0])


def _check_dataset(dataset: FeatureDataset) -> tuple[np.ndarray, ...]:
    """Concrete numpy views of the dataset after shape and content checks."""
    spatial = np.asarray(dataset.spatial)
    temporal = np.asarray(dataset.temporal)
    mask = np.asarray(dataset.allowed)
    actions = np.asarray(dataset.actions)
    valid = np.asarray(dataset.valid)
    path = None if dataset.path is None else np.asarray(dataset.path)
    if spatial.ndim != 4:
        raise InputError(f"spatial must have shape (E, T, A, K), got {spatial.shape}")
    e, t, a, k = spatial.shape
    if k != len(OBJECTS):
        raise InputError(f"spatial has K={k} objects, expected {len(OBJECTS)} ({OBJECTS})")
    expected = {
        "temporal": (temporal, (e, t, a, k)),
        "allowed": (mask, (e, t, a)),
        "actions": (actions, (e, t)),
        "valid": (valid, (e, t)),
        **({} if path is None else {"path": (path, (e, t, a))}),
    }
    for name, (arr, shape) in expected.items():
        if arr.shape != shape:
            raise InputError(f"{name} must have shape {shape} to match spatial, got {arr.shape}")
    if not np.issubdtype(actions.dtype, np.integer):
        raise InputError(f"actions must be integers, got dtype {actions.dtype}")
    mask = mask.astype(bool)
    valid = valid.astype(bool)
    if not valid.any():
        raise InputError("valid is False everywhere: the dataset has no timesteps")
    return spatial, temporal, path, mask, actions, valid


def _first(where: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.argwhere(where)[0])


def _check_actions(actions: np.ndarray, mask: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Demonstrated actions in range and allowed; returns them clipped into range."""
    num_actions = mask.shape[-1]
    out_of_range = valid & ((actions < 0) | (actions >= num_actions))
    if out_of_range.any():
        e, t = _first(out_of_range)
        raise InputError(
            f"demonstrated action {int(actions[e, t])} at episode {e}, timestep {t} is out of "
            f"range [0, {num_actions})"
        )
    none_allowed = valid & ~mask.any(axis=-1)
    if none_allowed.any():
        e, t = _first(none_allowed)
        raise InputError(f"episode {e}, timestep {t} is valid but all of its actions are masked")
    safe = np.clip(actions, 0, num_actions - 1)
    forbidden = valid & ~np.take_along_axis(mask, safe[..., None], axis=-1)[..., 0]
    if forbidden.any():
        e, t = _first(forbidden)
        raise InputError(
            f"demonstrated action {int(actions[e, t])} at episode {e}, timestep {t} is forbidden "
            "by its mask"
        )
    return safe


def _check_distances(modules, spatial, temporal, path, checked) -> None:
    """Every distance a module reads, at allowed actions of valid timesteps, finite and >= 0."""
    for module in modules:
        for obj, k in zip(module.objects, module.object_indices, strict=True):
            d = _distance(module, k, spatial, temporal, path)
            for bad, what in ((~np.isfinite(d), "is {}"), (d < 0, "is negative ({})")):
                bad = checked & bad
                if bad.any():
                    e, t, a = _first(bad)
                    raise InputError(
                        f"{module.distance} distance to {obj!r} {what.format(d[e, t, a])} at "
                        f"episode {e}, timestep {t}, action {a} (module {module.name!r}); "
                        "features must be finite and non-negative"
                    )


def design_tensor(dataset: FeatureDataset, modules: Sequence[Module] | None = None) -> Design:
    """Lays a feature dataset out for the likelihood, checking it on the way.

    Runs on the host with concrete arrays (call it outside ``jit``). Padding timesteps are dropped.

    Args:
      dataset: Features of shapes ``(E, T, A, K)``, masks ``(E, T, A)``, actions and valid flags
        ``(E, T)``; see :class:`excavator_jax.irl.dataset.FeatureDataset`.
      modules: The modules of the reward; :func:`excavator_jax.irl.modules.default_modules` if None.

    Returns:
      The :class:`Design` with ``M`` = number of valid timesteps.

    Raises:
      InputError: On mismatched shapes; a NaN, infinite or negative distance of a module at an
        allowed action of a valid timestep (naming episode, timestep, action and object); a valid
        timestep whose actions are all masked (naming episode and timestep); a demonstrated action
        out of range or forbidden by its mask (naming episode, timestep and action); no modules.
    """
    modules = tuple(default_modules() if modules is None else modules)
    if not modules:
        raise InputError("modules is empty: the reward needs at least one module")
    for m in modules:
        if not isinstance(m, Module):
            raise TypeError(f"modules must hold Module instances, got {m!r}")
    spatial, temporal, path, mask, actions, valid = _check_dataset(dataset)
    safe_actions = _check_actions(actions, mask, valid)
    checked = valid[..., None] & mask  # (E, T, A): where distances enter the likelihood
    _check_distances(modules, spatial, temporal, path, checked)
    dist = pair_distances(modules, spatial, temporal, path).astype(np.float64)  # (P, E, T, A)
    dist = np.where(checked, dist, 0.0)[:, valid]  # (P, M, A)
    dtype = jax.dtypes.canonicalize_dtype(np.float64)  # float32, or float64 under x64
    onehot = np.eye(mask.shape[-1])[safe_actions[valid]]  # (M, A)
    return Design(
        dist=to_device(np.swapaxes(dist, 1, 2), dtype),
        owner=pair_owners(modules),
        unit_reward=to_device([m.unit_reward for m in modules], dtype),
        bias=to_device(np.where(mask[valid], 0.0, MASKED_LOGIT).T, dtype),
        actions_onehot=to_device(onehot.T, dtype),
    )


def log_policy(theta: Theta, design: Design) -> jax.Array:
    """Log-probabilities of the modular softmax policy.

    Args:
      theta: ``{"r": (N,), "gamma": (N,), "eta": ()}`` in constrained space.
      design: From :func:`design_tensor`.

    Returns:
      ``(M, A)`` ``log pi(a | s_m)``: log-softmax of ``Q / eta`` over the allowed actions, ``-inf``
      on masked actions (rows sum to 1 in probability over the allowed ones).
    """
    q = q_values(theta["r"], jnp.log(theta["gamma"]), design.dist, design.owner, design.unit_reward)
    z = (q / theta["eta"]).T  # (M, A)
    mask = design.allowed
    return jnp.where(mask, masked_log_softmax(z, mask), -jnp.inf)


def log_likelihood_from_weights(
    weights: jax.Array, log_gamma: jax.Array, design: Design
) -> jax.Array:
    """The log-likelihood from ``r / eta`` and ``log gamma``: the hot path of inference.

    The logits ``Q / eta`` are :func:`q_values` with ``r / eta`` in place of ``r``, so dividing
    by the temperature costs ``N`` divisions instead of one per (action, timestep).

    Args:
      weights: ``(N,)`` module weights over the temperature, ``r_n / eta`` (positive).
      log_gamma: ``(N,)`` log discounts, negative.
      design: From :func:`design_tensor`.

    Returns:
      ``()`` ``sum_m log pi(a_m | s_m)``.
    """
    z = q_values(weights, log_gamma, design.dist, design.owner, design.unit_reward)  # (A, M)
    zm = z + design.bias
    zmax = jax.lax.stop_gradient(jnp.max(zm, axis=0))  # (M,)
    # log pi of each timestep, each <= 0, summed last: the logits grow like 1 / eta, and the
    # difference of two sums over all timesteps (sum of chosen logits - sum of log-sum-exps) would
    # lose to float32 round-off what it measures. The demonstrated action is always allowed, so
    # the one-hot never meets a masked entry.
    chosen = jnp.sum(design.actions_onehot * z, axis=0) - zmax
    return jnp.sum(chosen - jnp.log(jnp.sum(jnp.exp(zm - zmax), axis=0)))


def log_likelihood_from_log_gamma(
    r: jax.Array, log_gamma: jax.Array, eta: jax.Array, design: Design
) -> jax.Array:
    """The log-likelihood with ``log gamma`` as input.

    Args:
      r: ``(N,)`` module weights on the simplex.
      log_gamma: ``(N,)`` log discounts, negative.
      eta: ``()`` softmax temperature, positive.
      design: From :func:`design_tensor`.

    Returns:
      ``()`` ``sum_m log pi(a_m | s_m)``.
    """
    return log_likelihood_from_weights(r / eta, log_gamma, design)


def pad_design(design: Design, timesteps: int) -> Design:
    """``design`` with padding timesteps up to ``timesteps``, the likelihood unchanged.

    A padding timestep allows one action and demonstrates it, so its ``log pi`` is exactly 0 and
    so is its gradient. Designs padded to one size share one compiled sampler (the design is a
    traced argument of it), as ``studies.calibrate`` does for its many fits. Built on the host.

    Raises:
      InputError: ``timesteps`` is smaller than the design's.
    """
    m = design.dist.shape[-1]
    if timesteps < m:
        raise InputError(f"pad_design: {timesteps} timesteps is fewer than the design's {m}")
    extra = timesteps - m
    bias, onehot = np.asarray(design.bias), np.asarray(design.actions_onehot)
    pad_bias = np.full((bias.shape[0], extra), MASKED_LOGIT, bias.dtype)
    pad_bias[0] = 0.0
    pad_onehot = (pad_bias == 0.0).astype(onehot.dtype)  # the one allowed action, demonstrated
    return design.replace(
        dist=to_device(np.pad(np.asarray(design.dist), ((0, 0), (0, 0), (0, extra)))),
        bias=to_device(np.concatenate([bias, pad_bias], axis=1)),
        actions_onehot=to_device(np.concatenate([onehot, pad_onehot], axis=1)),
    )


#: Timesteps a fit's design is padded to a multiple of (``pad_to_bucket``).
DESIGN_BUCKET = 1024


def pad_to_bucket(design: Design, bucket: int = DESIGN_BUCKET) -> Design:
    """``design`` padded (``pad_design``) to the next multiple of ``bucket`` timesteps.

    Designs of one bucket run on one compiled sampler: the fits of a study (seeds, module sets,
    demonstration counts) compile a sampler per bucket, not per data set. A small fit's
    compilation is almost all of its time, and a padding timestep costs what a real one does.
    """
    m = design.dist.shape[-1]
    return pad_design(design, max(bucket, -(-m // bucket) * bucket))


def _is_concrete(tree) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


def validate_theta(theta: Theta, num_modules: int, name: str = "theta") -> None:
    """Checks constrained parameters against their domain.

    ``r`` may sit on the closed simplex (corners included: the likelihood is defined there);
    ``gamma`` must lie in the open interval ``(0, 1)``; ``eta`` must be positive and finite.

    Args:
      theta: ``{"r": (N,), "gamma": (N,), "eta": ()}``, concrete arrays.
      num_modules: ``N``.
      name: what the messages call θ (``"params"`` for a fit file's key).

    Raises:
      InputError: Naming the offending parameter.
    """
    if not isinstance(theta, dict):
        raise TypeError(f"{name} must be a dict with keys r, gamma, eta, got {type(theta)}")
    missing = [k for k in ("r", "gamma", "eta") if k not in theta]
    if missing:
        raise InputError(f"{name} is missing {missing}; expected keys r, gamma, eta")
    r = np.asarray(theta["r"], dtype=np.float64)
    gamma = np.asarray(theta["gamma"], dtype=np.float64)
    eta = np.asarray(theta["eta"], dtype=np.float64)
    for key, x in (("r", r), ("gamma", gamma)):
        if x.shape != (num_modules,):
            raise InputError(
                f"{name}[{key!r}] must have shape ({num_modules},) (one per module), got {x.shape}"
            )
    if eta.shape != ():
        raise InputError(f"{name}['eta'] must be a scalar, got shape {eta.shape}")
    if not np.all(np.isfinite(r)) or np.any(r < 0) or np.any(r > 1):
        raise InputError(f"{name}['r'] must lie in [0, 1], got {r}")
    if abs(r.sum() - 1.0) > _SIMPLEX_ATOL:
        raise InputError(f"{name}['r'] must lie on the simplex (sum to 1), got sum {r.sum()}")
    if not np.all(np.isfinite(gamma)) or np.any(gamma <= 0) or np.any(gamma >= 1):
        raise InputError(f"{name}['gamma'] must lie in the open interval (0, 1), got {gamma}")
    if not np.isfinite(eta) or eta <= 0:
        raise InputError(f"{name}['eta'] must be positive and finite, got {eta}")


def log_likelihood_fn(design: Design) -> Callable[[Theta], jax.Array]:
    """Builds ``f(theta) -> log L``.

    The returned function is pure and not jitted; wrap it in ``jax.jit`` / ``jax.grad`` as needed.
    Called with concrete parameters it validates them first (:func:`validate_theta`); under a
    transformation (tracers) the check is skipped, since values are unknown at trace time.

    Args:
      design: From :func:`design_tensor`.

    Returns:
      ``f(theta)`` with ``theta = {"r": (N,), "gamma": (N,), "eta": ()}`` in constrained space,
      returning ``()`` ``sum_t log pi(a_t | s_t)`` over the valid timesteps.
    """

    def log_likelihood(theta: Theta) -> jax.Array:
        if _is_concrete(theta):
            validate_theta(theta, design.num_modules)
        return log_likelihood_from_log_gamma(
            theta["r"], jnp.log(theta["gamma"]), theta["eta"], design
        )

    return log_likelihood


def make_log_likelihood(
    dataset: FeatureDataset, modules: Sequence[Module] | None = None
) -> Callable[[Theta], jax.Array]:
    """The log-likelihood of a feature dataset (``features.features_of_demos`` makes one from
    demonstrations; ``runs.fitting`` chains the two).

    Args:
      dataset: A :class:`FeatureDataset`.
      modules: The modules of the reward; the paper's two if None.

    Returns:
      ``f(theta) -> ()`` as from :func:`log_likelihood_fn`.
    """
    if not isinstance(dataset, FeatureDataset):
        raise TypeError(
            "make_log_likelihood takes a FeatureDataset (excavator_jax.irl.features.features_of_demos "
            f"makes one from demonstrations), got {type(dataset).__name__}"
        )
    return log_likelihood_fn(design_tensor(dataset, modules))
