"""The episode pool's loop: a queue of episodes through a fixed pool of parallel slots.

:func:`make_pool_from_starts_fn` is the pool itself, from every queued episode's start state:
``vmap`` over the slots inside a ``lax.while_loop`` over decisions; a slot whose episode ends
takes the next queued one, so a call costs the episodes' total decisions. ``rollout`` builds on
it: its pools take the start states from one reset program per queue (``rollout.reset_queue``),
which every policy's pool of that queue shares. :class:`Trajectory` and :class:`Outcome` are what
every rollout of the library returns.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from excavator_jax.agents.policy import vmap_act, vmap_init
from excavator_jax.sim.env import NOOP, Env, State
from excavator_jax.sim.scene import arm_points

__all__ = ["SLOTS", "Outcome", "Trajectory", "make_pool_from_starts_fn"]

#: Parallel slots of the episode pool for large sets (``rollout.pool_slots`` sizes smaller ones).
SLOTS = 256


class Trajectory(NamedTuple):
    """What happened at each decision, stacked over time (leading axes ``(E, T)``).

    Attributes:
      qpos: ``(E, T, 3)`` joint angles before the decision, radians.
      obs: ``(E, T, OBS_SIZE)`` observation before the decision.
      allowed: ``(E, T, NUM_ACTIONS)`` allowed actions before the decision.
      action: ``(E, T)`` int32 action taken.
      active: ``(E, T)`` bool, the episode was not yet over when the decision was taken.
      bucket: ``(E, T, 3)`` bucket centre before the decision, metres.
    """

    qpos: jax.Array
    obs: jax.Array
    allowed: jax.Array
    action: jax.Array
    active: jax.Array
    bucket: jax.Array


class Outcome(NamedTuple):
    """How each episode ended, ``(E,)`` per field (the names of ``State``'s outcome fields).

    Attributes:
      success, collided, timed_out: bool outcomes (exactly one is true).
      collided_with: ``(E, len(COLLIDERS))`` bool over ``collision.COLLIDERS``.
      t: int32 decisions taken.
      path_length: metres the bucket travelled.
      min_clearance: metres, smallest clearance of the arm from the rock and the rover.
      tipping_margin: metres, the hydraulic machine's smallest tipping margin (NaN: servo).
    """

    success: jax.Array
    collided: jax.Array
    timed_out: jax.Array
    collided_with: jax.Array
    t: jax.Array
    path_length: jax.Array
    min_clearance: jax.Array
    tipping_margin: jax.Array


def _outcome(states: State) -> Outcome:
    return Outcome(*(getattr(states, name) for name in Outcome._fields))


def _take(tree, idx):
    # A NumPy leaf indexed by a traced index becomes a JAX array first (NumPy cannot take one).
    take = (lambda x: jnp.asarray(x)[idx]) if isinstance(idx, jax.Array) else (lambda x: x[idx])
    return jax.tree.map(take, tree)


class _Pool(NamedTuple):
    """The carry of the pool's ``while_loop``."""

    states: State  # (S,) the slots' episodes
    carries: Any  # (S, ...) the policy's memory per slot
    slot_episode: jax.Array  # (S,) int32 queue index of each slot's episode; -1: none
    queued: jax.Array  # () int32 episodes taken from the queue so far
    traj: Trajectory  # (C, T, ...) every queued episode's record
    out: Outcome  # (C,) every queued episode's outcome


def _empty_pool(starts: State, start_carries, slots: int, horizon: int) -> _Pool:
    """``slots`` empty slots (a placeholder state, done) and blank records for the queue
    ``starts`` (``C`` episodes of at most ``horizon`` decisions): the loop fills the slots."""
    queue = jax.tree.leaves(starts)[0].shape[0]
    states, carries = jax.tree.map(
        lambda x: jnp.zeros((slots,) + x.shape[1:], x.dtype), (starts, start_carries)
    )
    states = states.replace(done=jnp.ones((slots,), bool))
    row = lambda x: jnp.zeros((queue, horizon) + x.shape[1:], x.dtype)
    traj = Trajectory(
        qpos=row(states.data.qpos),
        obs=row(states.obs),
        allowed=row(states.allowed),
        action=jnp.full((queue, horizon), NOOP, jnp.int32),
        active=jnp.zeros((queue, horizon), bool),
        bucket=row(states.data.qpos),
    )
    out = jax.tree.map(lambda x: jnp.zeros((queue,) + x.shape[1:], x.dtype), _outcome(states))
    return _Pool(
        states=states,
        carries=carries,
        slot_episode=jnp.full((slots,), -1),
        queued=jnp.zeros((), jnp.int32),
        traj=traj,
        out=out,
    )


def _refill(c: _Pool, starts: State, start_carries, count, batch: int) -> _Pool:
    """Up to ``batch`` idle slots take the next of the first ``count`` queued episodes: a
    gather of their start states and memory (``start_carries``, computed before the loop)."""
    slots, queue = c.slot_episode.shape[0], c.traj.action.shape[0]
    idle = jnp.nonzero(c.slot_episode < 0, size=batch, fill_value=slots)[0]
    episodes = c.queued + jnp.arange(batch)
    ok = (idle < slots) & (episodes < count)
    where = jnp.where(ok, idle, slots)  # out of range: dropped
    taken = jnp.minimum(episodes, queue - 1)
    new_states, new_carries = _take(starts, taken), _take(start_carries, taken)
    put = lambda old, new: old.at[where].set(new, mode="drop")
    return c._replace(
        states=jax.tree.map(put, c.states, new_states),
        carries=jax.tree.map(put, c.carries, new_carries),
        slot_episode=c.slot_episode.at[where].set(episodes, mode="drop"),
        queued=c.queued + jnp.sum(ok),
    )


def _record(traj: Trajectory, episodes, t, states: State, active, arm) -> Trajectory:
    """Each slot's state into row ``(episodes, t)`` of ``traj`` (an episode index past the
    queue is dropped); the action is recorded apart."""
    put = lambda buf, x: buf.at[episodes, t].set(x, mode="drop")
    return traj._replace(
        qpos=put(traj.qpos, states.data.qpos),
        obs=put(traj.obs, states.obs),
        allowed=put(traj.allowed, states.allowed),
        active=put(traj.active, active),
        bucket=put(traj.bucket, arm_points(states.data.qpos, arm)[..., 3, :]),
    )


def _decide(c: _Pool, weights, act, env: Env, step_keys) -> _Pool:
    """One decision of every slot: act (an empty slot takes ``NOOP``), record, step; a slot
    whose episode ends records its outcome and final state, and is empty after.

    ``step_keys``: ``(C, T)`` the key of each queued episode's every decision.
    """
    queue, horizon = step_keys.shape[:2]
    live = c.slot_episode >= 0
    rows = jnp.where(live, c.slot_episode, queue)
    t = jnp.minimum(c.states.t, horizon - 1)
    ks = step_keys[jnp.maximum(c.slot_episode, 0), t]
    actions, carries = act(weights, c.carries, c.states, ks)
    actions = jnp.where(live, actions, NOOP).astype(jnp.int32)
    traj = _record(c.traj, rows, t, c.states, live, env.arm)
    traj = traj._replace(action=traj.action.at[rows, t].set(actions, mode="drop"))
    states = jax.vmap(env.step)(c.states, actions)
    ended = live & states.done
    ended_rows = jnp.where(ended, c.slot_episode, queue)
    out = jax.tree.map(
        lambda buf, x: buf.at[ended_rows].set(x, mode="drop"), c.out, _outcome(states)
    )
    # The final state's row; the rows after it are filled once the loop is over.
    final_rows = jnp.where(ended & (states.t < horizon), c.slot_episode, queue)
    traj = _record(traj, final_rows, jnp.minimum(states.t, horizon - 1), states, ~ended, env.arm)
    return _Pool(
        states=states,
        carries=carries,
        slot_episode=jnp.where(ended, -1, c.slot_episode),
        queued=c.queued,
        traj=traj,
        out=out,
    )


def _repeat_final_rows(traj: Trajectory, decisions) -> Trajectory:
    """After its end an episode's rows repeat its final state (recorded at row ``t``, its
    ``decisions``), as ``rollout.make_rollout_fn`` records them."""
    horizon = traj.action.shape[1]
    last = jnp.minimum(decisions, horizon - 1)
    after = jnp.arange(horizon)[None, :] > decisions[:, None]

    def fill(x):
        final = jnp.take_along_axis(x, last.reshape((-1, 1) + (1,) * (x.ndim - 2)), axis=1)
        return jnp.where(after.reshape(after.shape + (1,) * (x.ndim - 2)), final, x)

    return traj._replace(
        qpos=fill(traj.qpos),
        obs=fill(traj.obs),
        allowed=fill(traj.allowed),
        bucket=fill(traj.bucket),
    )


def make_pool_from_starts_fn(
    env: Env,
    init_fn,
    act_fn,
    slots: int = SLOTS,
    refill: int | None = None,
    act_block: int | None = None,
):
    """Episodes from a queue through a fixed pool of ``slots`` parallel slots, in one call.

    ``f(weights, starts (C,), keys (C,), contexts (C, ...) | None, count) -> (Outcome (C,),
    Trajectory)`` runs the first ``count`` queued episodes (``count`` is traced, so one compiled
    function serves any number up to ``C``) from their start states (``vmap(env.reset)`` of the
    queue's scenarios and masks) with the policy ``(init_fn, act_fn)`` and its shared ``weights``.
    Each decision steps every slot at once (``vmap``); a slot whose episode has ended takes the
    next queued episode (at most ``refill`` slots are restarted per decision, a quarter of the
    pool by default; a restart is a gather of its start state and memory), so no slot idles
    while episodes wait and the call costs the episodes' total decisions, not ``C`` times the
    longest. The loop ends when the queue is empty and every slot is done.

    Each episode's result depends only on its start, its key and its context, never on its slot
    or on the other episodes: decision ``t`` of an episode uses the ``t``-th of the keys split
    from the episode's key, as in ``rollout.make_rollout_fn``, whose results this reproduces.
    ``contexts`` are the per-episode contexts already picked (``None`` when the policy has none).
    The trajectory is recorded as ``make_rollout_fn`` records it: after an episode's end every
    row repeats its final state with the no-op action.
    """
    horizon = env.config.max_decisions
    init = vmap_init(init_fn)
    act = vmap_act(act_fn, act_block)

    def rollout(weights, starts, keys, contexts, count):
        pool = min(slots, keys.shape[0])
        batch = max(1, min(pool, refill or max(1, pool // 4)))
        split = jax.vmap(jax.random.split)(keys)
        k_init, k_steps = split[:, 0], split[:, 1]
        step_keys = jax.vmap(lambda k: jax.random.split(k, horizon))(k_steps)  # (C, T)

        # Every queued episode's memory, computed once, vectorised over the queue: a restart
        # inside the loop is then a gather. (Resetting inside the loop costs a whole batch of
        # resets, terrain generation included, at every decision that refills a slot, however
        # few slots are idle.)
        start_carries = init(weights, starts, k_init, contexts)

        def body(c: _Pool) -> _Pool:
            waiting = jnp.any(c.slot_episode < 0) & (c.queued < count)
            refill_fn = lambda c: _refill(c, starts, start_carries, count, batch)
            c = jax.lax.cond(waiting, refill_fn, lambda c: c, c)
            return _decide(c, weights, act, env, step_keys)

        def more(c: _Pool):
            return jnp.any(c.slot_episode >= 0) | (c.queued < count)

        end = jax.lax.while_loop(more, body, _empty_pool(starts, start_carries, pool, horizon))
        return end.out, _repeat_final_rows(end.traj, end.out.t)

    return rollout
