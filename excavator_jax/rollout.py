"""Whole episodes in one jitted call: ``vmap`` over episodes, ``lax.scan`` over decisions.

``make_rollout_fn(env, policy)`` builds ``f(scenarios, keys) -> (final_state, Trajectory)`` for a
chunk of episodes. Both demonstration recording (``demos``) and evaluation (``evaluate``) use it;
the caller jits once per chunk size.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from excavator_jax.env import Env, State
from excavator_jax.policies import Policy


class Trajectory(NamedTuple):
    """What happened at each decision, stacked over time (leading axes ``(E, T)``).

    Attributes:
      qpos: ``(E, T, 3)`` joint angles before the decision, radians.
      obs: ``(E, T, OBS_SIZE)`` observation before the decision.
      mask: ``(E, T, 7)`` allowed actions before the decision.
      action: ``(E, T)`` int32 action taken.
      active: ``(E, T)`` bool, the episode was not yet over when the decision was taken.
      bucket: ``(E, T, 3)`` bucket centre before the decision, metres.
    """

    qpos: jax.Array
    obs: jax.Array
    mask: jax.Array
    action: jax.Array
    active: jax.Array
    bucket: jax.Array


def make_rollout_fn(env: Env, policy: Policy):
    """``f(scenarios (E,), keys (E,), index (E,)) -> (final State (E,), Trajectory)``.

    Each episode's key is split into one key per decision (and one for the policy's init), so an
    episode's result depends only on its own scenario, key and index, never on its chunk.
    ``index`` (the episodes' positions in the whole set) picks each episode's context when the
    policy has ``contexts`` (episode ``i`` gets context ``i % K``). Once every episode of the
    chunk is over, the remaining decisions are skipped (``lax.cond``), so a chunk costs what its
    longest episode needs.
    """
    from excavator_jax.scene import arm_points

    horizon = env.config.max_decisions

    def rollout(scenarios, keys, index):
        states = jax.vmap(env.reset)(scenarios)
        split = jax.vmap(jax.random.split)(keys)
        k_init, k_steps = split[:, 0], split[:, 1]
        if policy.contexts is None:
            carries = jax.vmap(policy.init_fn)(states, k_init)
        else:
            count = jax.tree.leaves(policy.contexts)[0].shape[0]
            ctx = jax.tree.map(lambda c: c[index % count], policy.contexts)
            carries = jax.vmap(policy.init_fn)(states, k_init, ctx)
        step_keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, horizon))(k_steps), 0, 1)

        def decide(c, ks):
            states, carries = c
            actions, carries = jax.vmap(policy.act_fn)(carries, states, ks)
            actions = jnp.where(states.done, 6, actions).astype(jnp.int32)
            return (jax.vmap(env.step)(states, actions), carries), actions

        def skip(c, ks):
            return c, jnp.full(c[0].done.shape, 6, jnp.int32)

        def body(c, ks):
            states = c[0]
            c_next, actions = jax.lax.cond(jnp.all(states.done), skip, decide, c, ks)
            traj = Trajectory(
                qpos=states.data.qpos,
                obs=states.obs,
                mask=states.mask,
                action=actions,
                active=~states.done,
                bucket=arm_points(states.data.qpos, env.arm)[..., 3, :],
            )
            return c_next, traj

        (final, _), traj = jax.lax.scan(body, (states, carries), step_keys)
        return final, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), traj)

    return rollout


def episode_keys(seed: int, n: int) -> jax.Array:
    """One key per episode, ``(n,)``: episode ``i``'s key depends only on ``seed`` and ``i``."""
    base = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n))


__all__ = ["State", "Trajectory", "episode_keys", "make_rollout_fn"]
