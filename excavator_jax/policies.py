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
    """A named pair of pure functions; see the module docstring."""

    name: str
    init_fn: Callable[[State, jax.Array], Any]
    act_fn: Callable[[Any, State, jax.Array], tuple[jax.Array, Any]]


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
