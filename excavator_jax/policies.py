"""One policy interface for every agent: random, expert, modular IRL and behaviour cloning.

A ``Policy`` is a pair of pure functions over one episode (``vmap`` them for batches):

* ``init_fn(state, key) -> carry``: per-episode memory (``()`` for memoryless policies; a warm
  start for a planner);
* ``act_fn(carry, state, key) -> (action, carry)``: the action (int32 in 0..6), chosen among
  ``state.mask``'s allowed actions, and the updated memory.

Every policy sees the same action mask, the environment's (``env.action_mask(state)``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from excavator_jax.env import State


class Policy(NamedTuple):
    """A named pair of pure functions; see the module docstring.

    ``contexts`` (optional): a pytree with leading axis ``K`` of per-episode settings, e.g. the
    styles of several demonstrators. With it, ``init_fn(state, key, context)`` receives episode
    ``i``'s context ``contexts[i % K]`` (and usually keeps it in the carry).
    """

    name: str
    init_fn: Callable[..., Any]
    act_fn: Callable[[Any, State, jax.Array], tuple[jax.Array, Any]]
    contexts: Any = None


def masked_sample(key: jax.Array, logits: jax.Array, mask: jax.Array) -> jax.Array:
    """Sample an action from ``softmax(logits)`` restricted to ``mask``; int32 scalar."""
    return jax.random.categorical(key, jnp.where(mask, logits, -jnp.inf)).astype(jnp.int32)


def masked_argmax(logits: jax.Array, mask: jax.Array) -> jax.Array:
    """The allowed action with the largest logit; int32 scalar."""
    return jnp.argmax(jnp.where(mask, logits, -jnp.inf)).astype(jnp.int32)


def random_policy() -> Policy:
    """Uniform over the allowed actions."""

    def act(carry, state, key):
        return masked_sample(key, jnp.zeros(state.mask.shape), state.mask), carry

    return Policy("random", lambda state, key: (), act)


def module_q_values(params, spatial: jax.Array, temporal: jax.Array, modules) -> jax.Array:
    """``Q(s, a)`` of the modular reward for one state's lookahead features.

    Args:
      params: ``{"r": (N,), "gamma": (N,), ...}`` constrained.
      spatial, temporal: ``(7, K)`` from ``features.lookahead``.
      modules: the N modules.

    Returns:
      ``(7,)`` action values.
    """
    from excavator_jax.likelihood import q_values

    feats = {"spatial": spatial, "temporal": temporal}
    width = max(len(m.objects) for m in modules)
    rows, weights = [], []
    for m in modules:
        cols = [feats[m.distance][:, k] for k in m.object_indices]
        cols += [jnp.zeros_like(cols[0])] * (width - len(cols))
        rows.append(jnp.stack(cols, -1))
        weights.append([1.0] * len(m.object_indices) + [0.0] * (width - len(m.object_indices)))
    dist = jnp.stack(rows)[:, None]  # (N, 1, 7, O)
    unit = jnp.asarray([m.unit_reward for m in modules], spatial.dtype)
    return q_values(params, dist, jnp.asarray(weights, spatial.dtype), unit)[0]


def irl_policy(env, params, modules=None, *, greedy: bool = False, lookahead_config=None) -> Policy:
    """The modular-IRL agent: lookahead features of the state, then ``softmax(Q / eta)``.

    Args:
      env: the environment (geometry for the lookahead).
      params: ``{"r", "gamma", "eta"}`` constrained (a fit's point estimate, or known θ).
      modules: the reward's modules (the paper's two if None).
      greedy: act by ``argmax Q`` instead of sampling.
      lookahead_config: ``features.LookaheadConfig`` (closed-form kinematics by default).
    """
    from excavator_jax.features import LookaheadConfig, lookahead
    from excavator_jax.modules import default_modules

    modules = tuple(default_modules() if modules is None else modules)
    config = lookahead_config or LookaheadConfig()
    params = {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}

    def act(carry, state, key):
        spatial, temporal = lookahead(env, state.data.qpos, state.scenario, state.t, config)
        logits = module_q_values(params, spatial, temporal, modules) / params["eta"]
        if greedy:
            return masked_argmax(logits, state.mask), carry
        return masked_sample(key, logits, state.mask), carry

    return Policy("irl", lambda state, key: (), act)


#: Policy specs understood by ``policy_from_spec`` (and the CLI's ``--policy``).
SPEC_HELP = "random | expert | irl:FIT.json | bc:DIR"


def policy_from_spec(spec: str, env, *, greedy: bool = False) -> Policy:
    """Build a policy from a spec string: ``random``, ``expert``, ``irl:FIT.json`` or ``bc:DIR``.

    An ``irl:`` file may be a whole fit (``excavator-jax fit`` output) or hold only ``params``
    (and optionally ``modules``), so that known θ can generate demonstrations.

    Raises:
      ValueError: an unknown spec, or a file that is missing or invalid.
    """
    import os

    from excavator_jax import fileio

    if not isinstance(spec, str) or not spec:
        raise ValueError(f"policy: expected a spec ({SPEC_HELP}), got {spec!r}")
    kind, sep, arg = spec.partition(":")
    if kind == "random" and not sep:
        return random_policy()
    if kind == "expert" and not sep:
        from excavator_jax import expert

        # The default demonstrator as a one-style expert: the same compiled rollout as styled
        # demonstrations.
        return expert.styled_expert_policy(env, [expert.ExpertStyle()])
    if kind == "irl" and arg:
        from excavator_jax.inference import params_from_json

        record = fileio.read_json(arg, f"policy {spec!r}")
        try:
            params, modules = params_from_json(record)
        except ValueError as err:
            raise ValueError(f"policy {spec!r}: invalid fit file: {err}") from None
        return irl_policy(env, params, modules, greedy=greedy)
    if kind == "bc" and arg:
        if not os.path.isdir(arg):
            raise ValueError(f"policy {spec!r}: no such checkpoint folder {arg!r}")
        from excavator_jax import bc

        try:
            return bc.bc_policy(arg)
        except ValueError as err:
            raise ValueError(f"policy {spec!r}: {err}") from None
    raise ValueError(f"policy: unknown spec {spec!r}; expected {SPEC_HELP}")
