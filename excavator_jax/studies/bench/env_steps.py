"""The bench's ``env`` comparison: batched decisions per second of a uniformly random allowed
action, ``jit(vmap(env.step))`` against the native peer's ``step``.

Both sides take one decision from the reset states of the same episodes; the JAX side is
compiled ahead of time and run once before it is timed (:func:`prepare_batched`, which
``experiments/bench_env.py`` also uses for the pieces of a decision), the peer called once.
"""

from __future__ import annotations

import itertools
import time

import jax
import jax.numpy as jnp
from jax.sharding import NamedSharding, PartitionSpec

from excavator_jax.runs.rollout import default_mesh


def make_random_step(env):
    """``f(state, key) -> state``: one decision of a uniformly random allowed action."""

    def policy_step(state, key):
        logits = jnp.where(state.mask, 0.0, -jnp.inf)
        return env.step(state, jax.random.categorical(key, logits))

    return policy_step


def prepare_batched(fn, states, episodes: int):
    """``(run, compile_s)``: ``jit(vmap(fn))`` compiled ahead of time and run once; each
    ``run()`` times one call (seconds) with the next repeat's keys."""
    f = jax.jit(jax.vmap(fn))
    # With several devices (e.g. one CPU device per core, as the command line sets up) the
    # episodes are split over them: each device steps its own part.
    mesh = default_mesh()
    place = lambda x: x
    if mesh is not None and episodes % mesh.size == 0:
        sharding = NamedSharding(mesh, PartitionSpec("episodes"))
        place = lambda x: jax.device_put(x, sharding)
    states = place(states)
    keys = place(jax.random.split(jax.random.key(0), episodes))
    t0 = time.perf_counter()
    compiled = f.lower(states, keys).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(states, keys))

    repeat = itertools.count(1)

    def run() -> float:
        keys = place(jax.random.split(jax.random.key(next(repeat)), episodes))
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(states, keys))
        return time.perf_counter() - t0

    return run, compile_s
