"""Whole episodes in one jitted call, and the chunk runner that feeds them.

* :func:`make_pool_rollout_fn`: a queue of episodes through a fixed pool of parallel slots
  (``pool.make_pool_from_starts_fn``: ``vmap`` over the slots inside a ``lax.while_loop`` over
  decisions); a slot whose episode ends takes the next queued one, so a call costs the episodes'
  total decisions.
* :func:`run_pool`: that rollout as two compiled programs, the queue's reset
  (:func:`reset_queue`, once per environment and queue shape, shared by every policy) and the pool
  from its start states (:func:`run_pool_from_starts`, once per environment, policy functions,
  slots and mesh) — the policy's ``weights`` and ``contexts`` are traced arguments, so new
  weights, new θ or a batch of θ reuse the compiled program. With a mesh, one independent pool
  per device.
* :class:`ChunkRunner`: a set of episodes run chunk by chunk through :func:`run_pool`;
  demonstration recording (``demos``) and evaluation (``evaluation``) both run on it.
* :func:`make_rollout_fn`: the plain form, ``vmap`` over episodes inside a ``lax.scan`` over the
  150 decisions (a chunk costs what its longest episode needs); the pool's reference.

Both give each episode the same keys, so they produce the same episodes.
"""

from __future__ import annotations

import concurrent.futures
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from excavator_jax.agents.policy import Policy, num_contexts, vmap_act, vmap_init
from excavator_jax.core import processes
from excavator_jax.core.host import padded_count
from excavator_jax.core.keys import episode_keys, take_keys
from excavator_jax.runs import chunks
from excavator_jax.runs.pool import SLOTS, Outcome, Trajectory, _take, make_pool_from_starts_fn
from excavator_jax.sim.env import NOOP, Env, episode_checked
from excavator_jax.sim.scenarios import Scenarios
from excavator_jax.sim.scene import arm_points

__all__ = [
    "MIN_SLOTS",
    "ChunkRunner",
    "default_mesh",
    "make_pool_rollout_fn",
    "make_rollout_fn",
    "pool_slots",
    "reset_queue",
    "run_chunks",
    "run_pool",
    "run_pool_from_starts",
]

#: Small sets get a pool of the next power of two at or above their size (``SLOTS`` at most),
#: but at least ``MIN_SLOTS``, so that sets of similar size share one compiled function.
MIN_SLOTS = 64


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
    weights = policy.weights

    def rollout(scenarios, keys, index):
        states = jax.vmap(env.reset)(scenarios)
        split = jax.vmap(jax.random.split)(keys)
        k_init, k_steps = split[:, 0], split[:, 1]
        contexts = _contexts_of(policy, index)
        init = vmap_init(policy.init_fn)
        carries = init(weights, states, k_init, contexts)
        step_keys = jnp.swapaxes(jax.vmap(lambda k: jax.random.split(k, horizon))(k_steps), 0, 1)
        act = vmap_act(policy.act_fn, policy.act_block)

        def decide(c, ks):
            states, carries = c
            actions, carries = act(weights, carries, states, ks)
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
                allowed=states.allowed,
                action=actions,
                active=~states.done,
                bucket=arm_points(states.data.qpos, env.arm)[..., 3, :],
            )
            return c_next, traj

        (final, _), traj = jax.lax.scan(body, (states, carries), step_keys)
        return final, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), traj)

    return rollout


def make_pool_rollout_fn(
    env: Env,
    init_fn,
    act_fn,
    slots: int = SLOTS,
    refill: int | None = None,
    act_block: int | None = None,
):
    """The pool of ``pool.make_pool_from_starts_fn`` from the queue's scenarios, in one call.

    ``f(weights, scenarios (C,), keys (C,), contexts (C, ...) | None, count, checked=None) ->
    (Outcome (C,), Trajectory)``: every queued episode is reset first (``vmap(env.reset)``, with
    ``checked``, the colliders each episode's mask variant checks, ``(C, len(COLLIDERS))`` bool;
    ``None``: the environment's ``EnvConfig.mask``), then the first ``count`` run through the
    pool.
    """
    from_starts = make_pool_from_starts_fn(env, init_fn, act_fn, slots, refill, act_block)

    def rollout(weights, scenarios, keys, contexts, count, checked=None):
        return from_starts(weights, _reset_all(env, scenarios, checked), keys, contexts, count)

    return rollout


def _reset_all(env: Env, scenarios, checked):
    reset = jax.vmap(env.reset)
    return reset(scenarios) if checked is None else reset(scenarios, checked)


@functools.partial(jax.jit, static_argnames=("env", "mesh"))
def reset_queue(scenarios, checked, *, env, mesh=None):
    """Every queued episode's start state (``vmap(env.reset)``), compiled once per ``(env, mesh)``
    and queue shape: the pools of every policy on one queue share this program, each compiled
    from start states (:func:`run_pool_from_starts`). With a ``mesh``, each device resets its
    own contiguous part of the queue."""
    if mesh is None:
        return _reset_all(env, scenarios, checked)
    split = PartitionSpec("episodes")
    return jax.shard_map(
        lambda s, m: _reset_all(env, s, m),
        mesh=mesh,
        in_specs=(split, split),
        out_specs=split,
        check_vma=False,
    )(scenarios, checked)


@functools.partial(
    jax.jit, static_argnames=("env", "init_fn", "act_fn", "slots", "mesh", "act_block")
)
def run_pool_from_starts(
    weights,
    starts,
    keys,
    contexts,
    count,
    *,
    env,
    init_fn,
    act_fn,
    slots,
    mesh=None,
    act_block=None,
):
    """The pool from start states, compiled once per ``(env, init_fn, act_fn, slots, mesh,
    act_block)`` and argument shapes.

    ``weights``, ``starts``, ``keys``, ``contexts`` and ``count`` are traced: new weights, new θ,
    other scenarios or other mask variants run the same program. With a ``mesh`` (one axis,
    ``"episodes"``) the queue is split into one contiguous part per device, each run by its own
    pool of ``slots / devices`` slots and its own loop, so no device waits for another between
    decisions; ``count`` then holds one count per device, and ``weights`` are replicated.
    """
    if mesh is None:
        pool = make_pool_from_starts_fn(env, init_fn, act_fn, slots, act_block=act_block)
        return pool(weights, starts, keys, contexts, count)
    local = make_pool_from_starts_fn(env, init_fn, act_fn, slots // mesh.size, act_block=act_block)
    split = PartitionSpec("episodes")
    return jax.shard_map(
        lambda p, s, k, c, n: local(p, s, k, c, n[0]),
        mesh=mesh,
        in_specs=(PartitionSpec(), split, split, split, split),
        out_specs=split,
        check_vma=False,
    )(weights, starts, keys, contexts, count)


def run_pool(
    weights,
    scenarios,
    keys,
    contexts,
    checked,
    count,
    *,
    env,
    init_fn,
    act_fn,
    slots,
    mesh=None,
    act_block=None,
):
    """The pool rollout of a queue of scenarios: :func:`reset_queue`, then
    :func:`run_pool_from_starts` (the arguments as there; ``checked`` the colliders of the
    episodes' mask variants, ``(C, len(COLLIDERS))`` bool, or ``None`` for the environment's).
    Two programs, so that a
    second policy on a queue of the same shape compiles only its pool.

    The pool's program is traced, lowered and compiled from the start states' shapes while a
    second thread compiles and runs the reset: tracing holds the interpreter, XLA's compilation
    does not, so on a machine with a core to spare a first call costs less than the two one
    after the other. Programs already compiled are read from JAX's caches either way."""
    static = dict(
        env=env, init_fn=init_fn, act_fn=act_fn, slots=slots, mesh=mesh, act_block=act_block
    )
    reset = reset_queue.lower(scenarios, checked, env=env, mesh=mesh)
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="reset") as background:
        starts = background.submit(reset_queue, scenarios, checked, env=env, mesh=mesh)
        # The reset's outputs as they will come: committed to the device, or split over the mesh.
        sharding = None if mesh is None else NamedSharding(mesh, PartitionSpec("episodes"))
        shapes = jax.tree.map(
            lambda o: jax.ShapeDtypeStruct(o.shape, o.dtype, sharding=sharding), reset.out_info
        )
        run_pool_from_starts.lower(weights, shapes, keys, contexts, count, **static).compile()
        return run_pool_from_starts(weights, starts.result(), keys, contexts, count, **static)


def default_mesh():
    """A one-axis mesh (``"episodes"``) over this process's JAX devices, or ``None`` with one
    device. (In a run over several processes, each runs its own chunks on its own devices:
    ``core.processes``.)"""
    devices = jax.local_devices()
    if len(devices) < 2:
        return None
    from jax.sharding import Mesh

    return Mesh(np.asarray(devices), ("episodes",))


def pool_slots(n: int, chunk_size: int, slots: int = SLOTS, devices: int = 1) -> int:
    """Slots of the episode pool for ``n`` episodes in chunks of ``chunk_size`` (see ``SLOTS``)."""
    fit = padded_count(n, MIN_SLOTS)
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
        fit = padded_count(self.n, MIN_SLOTS)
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
        self._checked = episode_checked(env.config.mask if masks is None else masks, self.n)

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
            self.policy.weights,
            self._scenarios[idx],
            take_keys(self._keys, idx),
            _contexts_of(self._host_policy, idx),
            self._checked[idx],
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

    See :class:`ChunkRunner`: results depend only on ``seed`` and each episode's index. Over
    many processes (``core.processes``) the chunks are shared, each process yielding all.
    """
    runner = ChunkRunner(
        env, policy, scenarios, seed, chunk_size, slots=slots, masks=masks, queue=queue
    )
    starts = list(runner.starts)
    decode = lambda data: chunks.chunk_from_bytes(data, Outcome)
    shared = processes.current().share(starts, runner, chunks.chunk_to_bytes, decode, desc)
    bar = tqdm(
        shared, desc=desc, total=len(starts), disable=not progress, unit="chunk", leave=False
    )
    for start, (out, traj) in zip(starts, bar):
        yield start, min(start + runner.size, runner.n), out, traj
