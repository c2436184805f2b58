"""Episode keys, and key arrays cut and joined on the host.

Episode ``i``'s key depends only on the seed and ``i`` (``episode_keys``), so a run of any chunk
size, any order or any subset draws the same randomness for the same episode. Indexing a device
key array compiles a small gather for every new shape; ``take_keys`` and ``concat_keys`` work on
the keys' data on the host instead, with the same keys as a result.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core.host import padded_count

__all__ = ["concat_keys", "episode_keys", "split_seed", "stack_keys", "take_keys"]


def episode_keys(seed: int, n: int) -> jax.Array:
    """One key per episode, ``(n,)``: episode ``i``'s key depends only on ``seed`` and ``i``.

    Drawn for the next power of two of ``n`` (at least 16) and cut on the host, so that every
    ``n`` of one power of two shares one small program."""
    n = int(n)
    drawn = padded_count(n, 16)
    return take_keys(_fold_in_each(jax.random.key(seed), drawn), np.arange(n))


@functools.partial(jax.jit, static_argnums=1)
def _fold_in_each(base: jax.Array, n: int) -> jax.Array:
    # One small program per ``n``; run eagerly, the same folds compile several per ``n``.
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n))


def split_seed(seed: int, n: int = 2) -> tuple[jax.Array, ...]:
    """``tuple(jax.random.split(jax.random.key(seed), n))``, the same keys, from one compiled
    program per ``n`` (eagerly, the seeding, the split and the unpacking compile three)."""
    return _split_seed(np.int64(seed) if np.ndim(seed) == 0 else seed, int(n))


@functools.partial(jax.jit, static_argnums=1)
def _split_seed(seed, n: int) -> tuple[jax.Array, ...]:
    return tuple(jax.random.split(jax.random.key(seed), n))


def take_keys(keys: jax.Array, index) -> jax.Array:
    """``keys[index]`` for a host ``index``, gathered on the host."""
    data = np.asarray(jax.random.key_data(keys))[np.asarray(index)]
    return jax.random.wrap_key_data(data, impl=jax.random.key_impl(keys))


def concat_keys(parts) -> jax.Array:
    """The key arrays ``parts`` end to end, joined on the host."""
    parts = list(parts)
    data = np.concatenate([np.asarray(jax.random.key_data(k)) for k in parts])
    return jax.random.wrap_key_data(data, impl=jax.random.key_impl(parts[0]))


def stack_keys(keys) -> jax.Array:
    """The keys ``keys`` (each a single key) stacked into a ``(len(keys),)`` array, on the
    host."""
    keys = list(keys)
    data = np.stack([np.asarray(jax.random.key_data(k)) for k in keys])
    return jax.random.wrap_key_data(data, impl=jax.random.key_impl(keys[0]))
