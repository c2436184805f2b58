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

__all__ = ["concat_keys", "episode_keys", "take_keys"]


def episode_keys(seed: int, n: int) -> jax.Array:
    """One key per episode, ``(n,)``: episode ``i``'s key depends only on ``seed`` and ``i``."""
    return _fold_in_each(jax.random.key(seed), int(n))


@functools.partial(jax.jit, static_argnums=1)
def _fold_in_each(base: jax.Array, n: int) -> jax.Array:
    # One small program per ``n``; run eagerly, the same folds compile several per ``n``.
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n))


def take_keys(keys: jax.Array, index) -> jax.Array:
    """``keys[index]`` for a host ``index``, gathered on the host."""
    data = np.asarray(jax.random.key_data(keys))[np.asarray(index)]
    return jax.random.wrap_key_data(data, impl=jax.random.key_impl(keys))


def concat_keys(parts) -> jax.Array:
    """The key arrays ``parts`` end to end, joined on the host."""
    parts = list(parts)
    data = np.concatenate([np.asarray(jax.random.key_data(k)) for k in parts])
    return jax.random.wrap_key_data(data, impl=jax.random.key_impl(parts[0]))
