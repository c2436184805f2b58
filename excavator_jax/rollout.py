"""Whole episodes in one jitted call: ``vmap`` over episodes, ``lax.scan`` over decisions.

``make_rollout_fn(env, policy)`` builds ``f(scenarios, keys) -> (final_state, Trajectory)`` for a
chunk of episodes. Both demonstration recording (``demos``) and evaluation (``evaluate``) use it;
neither jits for you twice: the caller jits once per chunk size.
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


def make_rollout_fn(env: Env, policy: Policy, record: bool = True):
    """``f(scenarios (E,), keys (E,)) -> (final State (E,), Trajectory | None)``.

    Each episode's key is split into one key per decision (and one for the policy's init), so an
    episode's result depends only on its own scenario and key, never on its chunk.
    """
    from excavator_jax.scene import arm_points

    horizon = env.config.max_decisions

    def episode(scenario, key):
        k_init, k_steps = jax.random.split(key)
        state = env.reset(scenario)
        carry = policy.init_fn(state, k_init)

        def body(c, k):
            state, carry = c
            action, carry_new = policy.act_fn(carry, state, k)
            action = jnp.where(state.done, 6, action).astype(jnp.int32)
            nxt = env.step(state, action)
            out = None
            if record:
                out = Trajectory(
                    qpos=state.data.qpos,
                    obs=state.obs,
                    mask=state.mask,
                    action=action,
                    active=~state.done,
                    bucket=arm_points(state.data.qpos, env.arm)[3],
                )
            return (nxt, carry_new), out

        (final, _), traj = jax.lax.scan(body, (state, carry), jax.random.split(k_steps, horizon))
        return final, traj

    return jax.vmap(episode)


def episode_keys(seed: int, n: int) -> jax.Array:
    """One key per episode, ``(n,)``: episode ``i``'s key depends only on ``seed`` and ``i``."""
    base = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n))


__all__ = ["State", "Trajectory", "episode_keys", "make_rollout_fn"]
