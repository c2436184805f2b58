"""The bench's ``env`` comparison: batched decisions per second of a uniformly random allowed
action, ``jit(vmap(env.step))`` against the native peer's ``step``.

Both sides take one decision from the reset states of the same episodes; the JAX side is
compiled ahead of time and run once before it is timed (:func:`prepare_batched`, which also
times the pieces of a decision), the peer called once.
"""

from __future__ import annotations

import itertools
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from excavator_jax.runs.rollout import default_mesh
from excavator_jax.sim.env import Env
from excavator_jax.sim.scenarios import sample_scenarios
from excavator_jax.studies.bench import native, timing
from excavator_jax.studies.bench.config import BenchConfig


def make_random_step(env):
    """``f(state, key) -> state``: one decision of a uniformly random allowed action."""

    def policy_step(state, key):
        logits = jnp.where(state.allowed, 0.0, -jnp.inf)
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


def env_pair(env: Env, config: BenchConfig) -> dict:
    """Decisions per second of both sides on ``config.env_episodes`` episodes (one decision from
    their reset states), and ``ratio`` = JAX / native."""
    n = config.env_episodes
    scenarios = sample_scenarios(n, config.seed + 1)
    states = jax.jit(jax.vmap(env.reset))(scenarios)
    run_jax, _ = prepare_batched(make_random_step(env), states, n)
    peer = native.make_native(env, scenarios, native.heightfields(env, scenarios))
    start = peer.reset()
    rng = np.random.default_rng(config.seed)

    def native_decision():
        return peer.step(start, peer.random_actions(start, rng))

    native_decision()  # warm-up
    t = timing.paired_times(
        lambda: (run_jax(), None), timing.timed(native_decision), config.repeats
    )
    jax_rate, native_rate = n / t["jax_s"], n / t["native_s"]
    return {
        "jax_steps_per_s": jax_rate,
        "native_steps_per_s": native_rate,
        "ratio": jax_rate / native_rate,
        "pair_ratios": t["pair_ratios"],
    }
