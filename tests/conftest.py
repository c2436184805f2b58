"""Shared, compiled-once fixtures: JIT compilation dominates the suite's time on CPU."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

import excavator_jax as ex


@pytest.fixture(scope="session")
def env():
    return ex.make_env()


@pytest.fixture(scope="session")
def scenarios():
    """Eight valid LHS scenarios, drawn once."""
    return ex.sample_scenarios(8, seed=123)


@pytest.fixture(scope="session")
def reset_fn(env):
    return jax.jit(jax.vmap(env.reset))


@pytest.fixture(scope="session")
def step_fn(env):
    return jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="session")
def random_rollout_fn(env):
    """``f(states, key) -> (final_state, trajectory)``: 150 random masked decisions, vmapped."""

    def rollout(states, key):
        def body(states, k):
            keys = jax.random.split(k, states.t.shape[0])
            logits = jnp.where(states.mask, 0.0, -jnp.inf)
            actions = jax.vmap(jax.random.categorical)(keys, logits)
            nxt = jax.vmap(env.step)(states, actions)
            return nxt, (nxt.data.qpos, nxt.t, nxt.done, nxt.success, nxt.collided, actions)

        keys = jax.random.split(key, env.config.max_decisions)
        return jax.lax.scan(body, states, keys)

    return jax.jit(rollout)
