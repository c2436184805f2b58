"""Whole episodes in one jitted call.

* ``make_pool_rollout_fn(env, policy, slots)``: a queue of episodes through a fixed pool of
  parallel slots (``vmap`` over the slots inside a ``lax.while_loop`` over decisions); a slot
  whose episode ends takes the next queued one, so a call costs the episodes' total decisions.
  Demonstration recording (``demos``) and evaluation (``evaluate``) both run on it.
* ``make_rollout_fn(env, policy)``: the plain form, ``vmap`` over episodes inside a ``lax.scan``
  over the 150 decisions; a chunk costs what its longest episode needs.

Both give each episode the same keys, so they produce the same episodes.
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


class Outcome(NamedTuple):
    """How each episode ended, ``(E,)`` per field (the names of ``State``'s outcome fields).

    Attributes:
      success, collided, timed_out: bool outcomes (exactly one is true).
      collided_with: ``(E, 4)`` bool over ``collision.COLLIDERS``.
      t: int32 decisions taken.
      path_length: metres the bucket travelled.
      min_clearance: metres, smallest clearance of the arm from the rock and the rover.
    """

    success: jax.Array
    collided: jax.Array
    timed_out: jax.Array
    collided_with: jax.Array
    t: jax.Array
    path_length: jax.Array
    min_clearance: jax.Array


def _outcome(states: State) -> Outcome:
    return Outcome(*(getattr(states, name) for name in Outcome._fields))


def make_pool_rollout_fn(env: Env, policy: Policy, slots: int = 256, refill: int | None = None):
    """Episodes from a queue through a fixed pool of ``slots`` parallel slots, in one call.

    ``f(scenarios (C,), keys (C,), contexts (C, ...) | None, count) -> (Outcome (C,), Trajectory)``
    runs the first ``count`` queued episodes (``count`` is traced, so one compiled function
    serves any number up to ``C``). Each decision steps every slot at once (``vmap``); a slot
    whose episode has ended takes the next queued episode (at most ``refill`` slots are restarted
    per decision, a quarter of the pool by default, so the reset costs a fraction of a step), so no
    slot idles while episodes wait and the call costs the episodes' total decisions, not ``C``
    times the longest. The loop ends when the queue is empty and every slot is done.

    Each episode's result depends only on its scenario, its key and its context, never on its
    slot or on the other episodes: decision ``t`` of an episode uses the ``t``-th of the keys
    split from the episode's key, as in ``make_rollout_fn``, whose results this reproduces.
    ``contexts`` are the per-episode contexts already picked (``None`` when the policy has
    none). The trajectory is recorded as ``make_rollout_fn`` records it: after an episode's end
    every row repeats its final state with the no-op action.
    """
    from excavator_jax.scene import arm_points

    horizon = env.config.max_decisions

    def rollout(scenarios, keys, contexts, count):
        queue = keys.shape[0]
        pool = min(slots, queue)
        batch = max(1, min(pool, refill or max(1, pool // 4)))
        split = jax.vmap(jax.random.split)(keys)
        k_init, k_steps = split[:, 0], split[:, 1]
        step_keys = jax.vmap(lambda k: jax.random.split(k, horizon))(k_steps)  # (C, T)
        take = lambda tree, idx: jax.tree.map(lambda x: x[idx], tree)

        def start(episodes):
            states = jax.vmap(env.reset)(take(scenarios, episodes))
            if contexts is None:
                carries = jax.vmap(policy.init_fn)(states, k_init[episodes])
            else:
                carries = jax.vmap(policy.init_fn)(
                    states, k_init[episodes], take(contexts, episodes)
                )
            return states, carries

        # The slots start empty (a placeholder state, done) and fill from the queue ``batch`` at
        # a time inside the loop: one reset in the compiled program instead of two.
        shapes = jax.eval_shape(start, jnp.zeros((pool,), jnp.int32))
        states, carries = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
        states = states.replace(done=jnp.ones((pool,), bool))
        slot_episode = jnp.full((pool,), -1)  # -1: the slot holds no live episode
        row = lambda x: jnp.zeros((queue, horizon) + x.shape[1:], x.dtype)
        traj = Trajectory(
            qpos=row(states.data.qpos),
            obs=row(states.obs),
            mask=row(states.mask),
            action=jnp.full((queue, horizon), 6, jnp.int32),
            active=jnp.zeros((queue, horizon), bool),
            bucket=row(states.data.qpos),
        )
        out = jax.tree.map(lambda x: jnp.zeros((queue,) + x.shape[1:], x.dtype), _outcome(states))

        def restart(c):
            states, carries, slot_episode, queued = c
            idle = jnp.nonzero(slot_episode < 0, size=batch, fill_value=pool)[0]
            episodes = queued + jnp.arange(batch)
            ok = (idle < pool) & (episodes < count)
            where = jnp.where(ok, idle, pool)  # out of range: dropped
            new_states, new_carries = start(jnp.minimum(episodes, queue - 1))
            put = lambda old, new: old.at[where].set(new, mode="drop")
            states = jax.tree.map(put, states, new_states)
            carries = jax.tree.map(put, carries, new_carries)
            slot_episode = slot_episode.at[where].set(episodes, mode="drop")
            return states, carries, slot_episode, queued + jnp.sum(ok)

        def record(traj, episodes, t, states, active):
            put = lambda buf, x: buf.at[episodes, t].set(x, mode="drop")
            return traj._replace(
                qpos=put(traj.qpos, states.data.qpos),
                obs=put(traj.obs, states.obs),
                mask=put(traj.mask, states.mask),
                active=put(traj.active, active),
                bucket=put(traj.bucket, arm_points(states.data.qpos, env.arm)[..., 3, :]),
            )

        def body(c):
            states, carries, slot_episode, queued, traj, out = c
            waiting = jnp.any(slot_episode < 0) & (queued < count)
            states, carries, slot_episode, queued = jax.lax.cond(
                waiting, restart, lambda c: c, (states, carries, slot_episode, queued)
            )
            live = slot_episode >= 0
            rows = jnp.where(live, slot_episode, queue)
            t = jnp.minimum(states.t, horizon - 1)
            ks = step_keys[jnp.maximum(slot_episode, 0), t]
            actions, carries = jax.vmap(policy.act_fn)(carries, states, ks)
            actions = jnp.where(live, actions, 6).astype(jnp.int32)
            traj = record(traj, rows, t, states, live)
            traj = traj._replace(action=traj.action.at[rows, t].set(actions, mode="drop"))
            states = jax.vmap(env.step)(states, actions)
            ended = live & states.done
            ended_rows = jnp.where(ended, slot_episode, queue)
            out = jax.tree.map(
                lambda buf, x: buf.at[ended_rows].set(x, mode="drop"), out, _outcome(states)
            )
            # The final state's row; the rows after it are filled once the loop is over.
            final_rows = jnp.where(ended & (states.t < horizon), slot_episode, queue)
            traj = record(traj, final_rows, jnp.minimum(states.t, horizon - 1), states, ~ended)
            slot_episode = jnp.where(ended, -1, slot_episode)
            return states, carries, slot_episode, queued, traj, out

        def more(c):
            _, _, slot_episode, queued, _, _ = c
            return jnp.any(slot_episode >= 0) | (queued < count)

        init = (states, carries, slot_episode, jnp.zeros((), jnp.int32), traj, out)
        *_, traj, out = jax.lax.while_loop(more, body, init)
        # After its end an episode's rows repeat its final state (recorded at row ``t``).
        last = jnp.minimum(out.t, horizon - 1)
        after = jnp.arange(horizon)[None, :] > out.t[:, None]

        def fill(x):
            final = jnp.take_along_axis(x, last.reshape((-1, 1) + (1,) * (x.ndim - 2)), axis=1)
            return jnp.where(after.reshape(after.shape + (1,) * (x.ndim - 2)), final, x)

        traj = traj._replace(
            qpos=fill(traj.qpos), obs=fill(traj.obs), mask=fill(traj.mask), bucket=fill(traj.bucket)
        )
        return out, traj

    return rollout


def episode_keys(seed: int, n: int) -> jax.Array:
    """One key per episode, ``(n,)``: episode ``i``'s key depends only on ``seed`` and ``i``."""
    base = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n))


__all__ = [
    "Outcome",
    "State",
    "Trajectory",
    "episode_keys",
    "make_pool_rollout_fn",
    "make_rollout_fn",
]
