"""Whole episodes in one jitted call, and the chunk runner that feeds them.

* :func:`make_pool_rollout_fn`: a queue of episodes through a fixed pool of parallel slots
  (``vmap`` over the slots inside a ``lax.while_loop`` over decisions); a slot whose episode ends
  takes the next queued one, so a call costs the episodes' total decisions.
* :func:`run_pool`: that rollout compiled once per (environment, policy functions, slots,
  mesh) — the policy's ``params`` and ``contexts`` are traced arguments, so new weights, new θ or
  a batch of θ reuse the compiled program. With a mesh, one independent pool per device.
* :class:`ChunkRunner`: a set of episodes run chunk by chunk through :func:`run_pool`;
  demonstration recording (``demos``) and evaluation (``evaluation``) both run on it.
* :func:`make_rollout_fn`: the plain form, ``vmap`` over episodes inside a ``lax.scan`` over the
  150 decisions (a chunk costs what its longest episode needs); the pool's reference.

Both give each episode the same keys, so they produce the same episodes.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from excavator_jax.env import NOOP, Env, State, episode_masks
from excavator_jax.keys import episode_keys, take_keys
from excavator_jax.policy import Policy, num_contexts, vmap_act
from excavator_jax.scenarios import Scenarios
from excavator_jax.scene import arm_points

__all__ = [
    "MIN_SLOTS",
    "SLOTS",
    "ChunkRunner",
    "Outcome",
    "State",
    "Trajectory",
    "default_mesh",
    "episode_keys",
    "episode_masks",
    "make_pool_rollout_fn",
    "make_rollout_fn",
    "pool_slots",
    "run_chunks",
    "run_pool",
]

#: Parallel slots of the episode pool for large sets; small sets get the next power of two at or
#: above their size, but at least ``MIN_SLOTS``, so that sets of similar size share one compiled
#: function.
SLOTS = 256
MIN_SLOTS = 64


class Trajectory(NamedTuple):
    """What happened at each decision, stacked over time (leading axes ``(E, T)``).

    Attributes:
      qpos: ``(E, T, 3)`` joint angles before the decision, radians.
      obs: ``(E, T, OBS_SIZE)`` observation before the decision.
      mask: ``(E, T, NUM_ACTIONS)`` allowed actions before the decision.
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


class Outcome(NamedTuple):
    """How each episode ended, ``(E,)`` per field (the names of ``State``'s outcome fields).

    Attributes:
      success, collided, timed_out: bool outcomes (exactly one is true).
      collided_with: ``(E, len(COLLIDERS))`` bool over ``collision.COLLIDERS``.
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


def _take(tree, idx):
    # A NumPy leaf indexed by a traced index becomes a JAX array first (NumPy cannot take one).
    take = (lambda x: jnp.asarray(x)[idx]) if isinstance(idx, jax.Array) else (lambda x: x[idx])
    return jax.tree.map(take, tree)


def _contexts_of(policy: Policy, index):
    """Episode ``index``'s contexts, ``contexts[index % K]`` (None without contexts)."""
    count = num_contexts(policy)
    return None if count is None else _take(policy.contexts, index % count)


def make_rollout_fn(env: Env, policy: Policy):
    """``f(scenarios (E,), keys (E,), index (E,)) -> (final State (E,), Trajectory)``.

    Each episode's key is split into one key per decision (and one for the policy's init), so an
    episode's result depends only on its own scenario, key and index, never on its chunk.
    ``index`` (the episodes' positions in the whole set) picks each episode's context
    (``contexts[index % K]``). Once every episode of the chunk is over, the remaining decisions
    are skipped (``lax.cond``), so a chunk costs what its longest episode needs.
    """
    horizon = env.config.max_decisions
    params = policy.params

    def rollout(scenarios, keys, index):
        states = jax.vmap(env.reset)(scenarios)
        split = jax.vmap(jax.random.split)(keys)
        k_init, k_steps = split[:, 0], split[:, 1]
        contexts = _contexts_of(policy, index)
        init = jax.vmap(policy.init_fn, in_axes=(None, 0, 0, 0))
        carries = init(params, states, k_init, contexts)
        step_keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, horizon))(k_steps), 0, 1)
        act = vmap_act(policy.act_fn, policy.act_block)

        def decide(c, ks):
            states, carries = c
            actions, carries = act(params, carries, states, ks)
            actions = jnp.where(states.done, NOOP, actions).astype(jnp.int32)
            return (jax.vmap(env.step)(states, actions), carries), actions

        def skip(c, ks):
            return c, jnp.full(c[0].done.shape, NOOP, jnp.int32)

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


class _Pool(NamedTuple):
    """The carry of the pool's ``while_loop``."""

    states: State  # (S,) the slots' episodes
    carries: Any  # (S, ...) the policy's memory per slot
    slot_episode: jax.Array  # (S,) int32 queue index of each slot's episode; -1: none
    queued: jax.Array  # () int32 episodes taken from the queue so far
    traj: Trajectory  # (C, T, ...) every queued episode's record
    out: Outcome  # (C,) every queued episode's outcome


def make_pool_rollout_fn(
    env: Env,
    init_fn,
    act_fn,
    slots: int = SLOTS,
    refill: int | None = None,
    act_block: int | None = None,
):
    """Episodes from a queue through a fixed pool of ``slots`` parallel slots, in one call.

    ``f(params, scenarios (C,), keys (C,), contexts (C, ...) | None, count, masks=None) ->
    (Outcome (C,), Trajectory)`` runs the first ``count`` queued episodes (``count`` is traced, so one compiled
    function serves any number up to ``C``) with the policy ``(init_fn, act_fn)`` and its shared
    ``params``. Each decision steps every slot at once (``vmap``); a slot whose episode has ended
    takes the next queued episode (at most ``refill`` slots are restarted per decision, a quarter
    of the pool by default; every queued episode's start state is computed once, before the
    loop), so no slot idles while episodes wait and the call costs the episodes' total decisions, not ``C`` times the longest.
    The loop ends when the queue is empty and every slot is done.

    Each episode's result depends only on its scenario, its key and its context, never on its
    slot or on the other episodes: decision ``t`` of an episode uses the ``t``-th of the keys
    split from the episode's key, as in :func:`make_rollout_fn`, whose results this reproduces.
    ``contexts`` are the per-episode contexts already picked (``None`` when the policy has
    none); ``masks`` the per-episode mask variants, ``(C, len(COLLIDERS))`` bool (``None``: the
    environment's ``EnvConfig.mask``). The trajectory is recorded as :func:`make_rollout_fn` records it: after an episode's
    end every row repeats its final state with the no-op action.
    """
    horizon = env.config.max_decisions
    init = jax.vmap(init_fn, in_axes=(None, 0, 0, 0))
    act = vmap_act(act_fn, act_block)

    def rollout(params, scenarios, keys, contexts, count, masks=None):
        queue = keys.shape[0]
        pool = min(slots, queue)
        batch = max(1, min(pool, refill or max(1, pool // 4)))
        split = jax.vmap(jax.random.split)(keys)
        k_init, k_steps = split[:, 0], split[:, 1]
        step_keys = jax.vmap(lambda k: jax.random.split(k, horizon))(k_steps)  # (C, T)

        # Every queued episode's start state and memory, computed once, vectorised over the
        # queue: a restart inside the loop is then a gather. (Resetting inside the loop costs a
        # whole batch of resets, terrain generation included, at every decision that refills a
        # slot, however few slots are idle.)
        if masks is None:
            starts = jax.vmap(env.reset)(scenarios)
        else:
            starts = jax.vmap(env.reset)(scenarios, masks)
        start_carries = init(params, starts, k_init, contexts)

        def start(episodes):
            return _take(starts, episodes), _take(start_carries, episodes)

        # The slots start empty (a placeholder state, done) and fill from the queue ``batch`` at
        # a time inside the loop.
        states, carries = jax.tree.map(
            lambda x: jnp.zeros((pool,) + x.shape[1:], x.dtype), (starts, start_carries)
        )
        states = states.replace(done=jnp.ones((pool,), bool))
        row = lambda x: jnp.zeros((queue, horizon) + x.shape[1:], x.dtype)
        traj = Trajectory(
            qpos=row(states.data.qpos),
            obs=row(states.obs),
            mask=row(states.mask),
            action=jnp.full((queue, horizon), NOOP, jnp.int32),
            active=jnp.zeros((queue, horizon), bool),
            bucket=row(states.data.qpos),
        )
        out = jax.tree.map(lambda x: jnp.zeros((queue,) + x.shape[1:], x.dtype), _outcome(states))

        def restart(c: _Pool) -> _Pool:
            idle = jnp.nonzero(c.slot_episode < 0, size=batch, fill_value=pool)[0]
            episodes = c.queued + jnp.arange(batch)
            ok = (idle < pool) & (episodes < count)
            where = jnp.where(ok, idle, pool)  # out of range: dropped
            new_states, new_carries = start(jnp.minimum(episodes, queue - 1))
            put = lambda old, new: old.at[where].set(new, mode="drop")
            return c._replace(
                states=jax.tree.map(put, c.states, new_states),
                carries=jax.tree.map(put, c.carries, new_carries),
                slot_episode=c.slot_episode.at[where].set(episodes, mode="drop"),
                queued=c.queued + jnp.sum(ok),
            )

        def record(traj, episodes, t, states, active):
            put = lambda buf, x: buf.at[episodes, t].set(x, mode="drop")
            return traj._replace(
                qpos=put(traj.qpos, states.data.qpos),
                obs=put(traj.obs, states.obs),
                mask=put(traj.mask, states.mask),
                active=put(traj.active, active),
                bucket=put(traj.bucket, arm_points(states.data.qpos, env.arm)[..., 3, :]),
            )

        def body(c: _Pool) -> _Pool:
            waiting = jnp.any(c.slot_episode < 0) & (c.queued < count)
            c = jax.lax.cond(waiting, restart, lambda c: c, c)
            live = c.slot_episode >= 0
            rows = jnp.where(live, c.slot_episode, queue)
            t = jnp.minimum(c.states.t, horizon - 1)
            ks = step_keys[jnp.maximum(c.slot_episode, 0), t]
            actions, carries = act(params, c.carries, c.states, ks)
            actions = jnp.where(live, actions, NOOP).astype(jnp.int32)
            traj = record(c.traj, rows, t, c.states, live)
            traj = traj._replace(action=traj.action.at[rows, t].set(actions, mode="drop"))
            states = jax.vmap(env.step)(c.states, actions)
            ended = live & states.done
            ended_rows = jnp.where(ended, c.slot_episode, queue)
            out = jax.tree.map(
                lambda buf, x: buf.at[ended_rows].set(x, mode="drop"), c.out, _outcome(states)
            )
            # The final state's row; the rows after it are filled once the loop is over.
            final_rows = jnp.where(ended & (states.t < horizon), c.slot_episode, queue)
            traj = record(traj, final_rows, jnp.minimum(states.t, horizon - 1), states, ~ended)
            return _Pool(
                states=states,
                carries=carries,
                slot_episode=jnp.where(ended, -1, c.slot_episode),
                queued=c.queued,
                traj=traj,
                out=out,
            )

        def more(c: _Pool):
            return jnp.any(c.slot_episode >= 0) | (c.queued < count)

        init_pool = _Pool(
            states=states,
            carries=carries,
            slot_episode=jnp.full((pool,), -1),
            queued=jnp.zeros((), jnp.int32),
            traj=traj,
            out=out,
        )
        end = jax.lax.while_loop(more, body, init_pool)
        out, traj = end.out, end.traj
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


@functools.partial(
    jax.jit, static_argnames=("env", "init_fn", "act_fn", "slots", "mesh", "act_block")
)
def run_pool(
    params,
    scenarios,
    keys,
    contexts,
    masks,
    count,
    *,
    env,
    init_fn,
    act_fn,
    slots,
    mesh=None,
    act_block=None,
):
    """The pool rollout, compiled once per ``(env, init_fn, act_fn, slots, mesh, act_block)``.

    ``params``, ``scenarios``, ``keys``, ``contexts``, ``masks`` and ``count`` are traced: new
    weights, new θ or other mask variants run the same program. With a ``mesh`` (one axis, ``"episodes"``) the queue is split
    into one contiguous part per device, each run by its own pool of ``slots / devices`` slots and
    its own loop, so no device waits for another between decisions; ``count`` then holds one
    count per device, and ``params`` are replicated.
    """
    if mesh is None:
        return make_pool_rollout_fn(env, init_fn, act_fn, slots, act_block=act_block)(
            params, scenarios, keys, contexts, count, masks
        )
    from jax.sharding import PartitionSpec

    local = make_pool_rollout_fn(env, init_fn, act_fn, slots // mesh.size, act_block=act_block)
    split = PartitionSpec("episodes")
    fn = jax.shard_map(
        lambda p, s, k, c, m, n: local(p, s, k, c, n[0], m),
        mesh=mesh,
        in_specs=(PartitionSpec(), split, split, split, split, split),
        out_specs=split,
        check_vma=False,
    )
    return fn(params, scenarios, keys, contexts, masks, count)


def default_mesh():
    """A one-axis mesh (``"episodes"``) over every JAX device, or ``None`` with one device."""
    devices = jax.devices()
    if len(devices) < 2:
        return None
    from jax.sharding import Mesh

    return Mesh(np.asarray(devices), ("episodes",))


def pool_slots(n: int, chunk_size: int, slots: int = SLOTS, devices: int = 1) -> int:
    """Slots of the episode pool for ``n`` episodes in chunks of ``chunk_size`` (see ``SLOTS``)."""
    fit = max(MIN_SLOTS, 1 << max(0, int(n) - 1).bit_length())
    pool = min(slots, fit, chunk_size)
    return int(math.ceil(pool / devices) * devices)


class ChunkRunner:
    """Roll out the episodes of ``scenarios`` chunk by chunk: ``runner(start)`` runs one chunk.

    Every chunk is one call of :func:`run_pool`: a queue of ``chunk_size`` episodes (of the next
    power of two, at least ``MIN_SLOTS``, for a smaller set) through a pool of
    ``pool_slots(...)`` parallel slots (the last chunk's queue is only partly used). With
    a ``mesh`` of D devices (by default every device JAX sees; on a CPU, the command line gives
    JAX one device per core), the queue is split into D contiguous parts, each run by its own pool
    on its own device, and a chunk's episodes are spread evenly over the parts. Results depend
    only on each episode's key and context, not on the chunk size, the slots or the devices
    (the decisions exactly; recorded floats may differ in the last bit with the pool's width).

    Args:
      env, policy, scenarios: what to run, ``(n,)`` scenarios.
      seed: episode ``i``'s key is ``episode_keys(seed, n)[i]``, unless ``keys`` are given.
      chunk_size: episodes per call.
      slots: parallel episodes of the pool (at most).
      mesh: a one-axis ``"episodes"`` mesh, ``None`` for one device, or ``"default"``.
      keys: ``(n,)`` keys, one per episode, instead of those of ``seed`` (e.g. the same key for
        every posterior draw run on one scenario).
      masks: the episodes' action-mask variants: a name of ``env.MASKS`` for all, ``(n,)``
        names, or ``(n, len(COLLIDERS))`` bool; ``None``: the environment's ``EnvConfig.mask``.
      queue: chunks of ``queue`` episodes (a smaller set padded), to share a larger run's program.
    """

    def __init__(
        self,
        env: Env,
        policy: Policy,
        scenarios: Scenarios,
        seed: int,
        chunk_size: int,
        *,
        slots: int = SLOTS,
        mesh="default",
        keys: jax.Array | None = None,
        masks=None,
        queue: int | None = None,
    ):
        mesh = default_mesh() if isinstance(mesh, str) and mesh == "default" else mesh
        self.env, self.policy, self.mesh = env, policy, mesh
        self.devices = 1 if mesh is None else mesh.size
        self.n = len(scenarios)
        # A set smaller than a chunk runs as one queue of the next power of two (at least
        # ``MIN_SLOTS``): every queued episode is reset up front, so the queue is kept short, and
        # sets of similar size share one compiled function.
        fit = max(MIN_SLOTS, 1 << max(0, self.n - 1).bit_length())
        size = min(int(chunk_size), fit) if queue is None else int(queue)
        self.size = int(math.ceil(size / self.devices) * self.devices)
        self.starts = range(0, self.n, self.size)
        self.slots = pool_slots(
            self.n if queue is None else self.size, self.size, slots, self.devices
        )
        # Chunks are cut on the host (NumPy): indexing device arrays would compile a few small
        # gathers for every new chunk size.
        self._scenarios = jax.tree.map(np.asarray, scenarios)
        self._keys = episode_keys(seed, self.n) if keys is None else keys
        self._host_policy = policy._replace(contexts=jax.tree.map(np.asarray, policy.contexts))
        # Always explicit (the environment's own variant by default): one compiled program
        # whether or not a run mixes variants.
        self._masks = episode_masks(env.config.mask if masks is None else masks, self.n)

    def __call__(self, start: int):
        """``(Outcome, Trajectory)`` of episodes ``start .. start + chunk_size`` (numpy)."""
        stop = min(start + self.size, self.n)
        # The chunk's episodes spread evenly over the devices' parts (padded with repeats).
        part, d = self.size // self.devices, self.devices
        counts = (stop - start) // d + (np.arange(d) < (stop - start) % d)
        firsts = start + np.concatenate([[0], np.cumsum(counts)[:-1]])
        idx = np.concatenate(
            [np.resize(np.arange(f, f + max(c, 1)), part) for f, c in zip(firsts, counts)]
        )
        rows = np.concatenate([k * part + np.arange(c) for k, c in enumerate(counts)])
        count = np.asarray(counts if d > 1 else counts[0], np.int32)
        out, traj = run_pool(
            self.policy.params,
            self._scenarios[idx],
            take_keys(self._keys, idx),
            _contexts_of(self._host_policy, idx),
            self._masks[idx],
            count,
            env=self.env,
            init_fn=self.policy.init_fn,
            act_fn=self.policy.act_fn,
            act_block=self.policy.act_block,
            slots=self.slots,
            mesh=self.mesh,
        )
        return jax.tree.map(lambda x: np.asarray(x)[rows], (out, traj))


def run_chunks(
    env: Env,
    policy: Policy,
    scenarios: Scenarios,
    seed: int,
    chunk_size: int,
    progress: bool = True,
    desc: str = "episodes",
    *,
    slots: int = SLOTS,
    masks=None,
    queue: int | None = None,
):
    """Roll every scenario out, chunk by chunk; yields ``(start, stop, outcome, trajectory)``.

    See :class:`ChunkRunner`: results depend only on ``seed`` and each episode's index.
    """
    runner = ChunkRunner(
        env, policy, scenarios, seed, chunk_size, slots=slots, masks=masks, queue=queue
    )
    for start in tqdm(runner.starts, desc=desc, disable=not progress, unit="chunk", leave=False):
        out, traj = runner(start)
        yield start, min(start + runner.size, runner.n), out, traj
