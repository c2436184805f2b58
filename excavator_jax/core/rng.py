"""Random draws of shaped arrays, drawn flat: the same bits as JAX's, less to compile.

JAX's counter-based generator numbers an array's elements in row-major order, so a draw of
``math.prod(shape)`` elements reshaped to ``shape`` is, bit for bit, the draw of ``shape``. XLA's
CPU backend compiles the flat draw faster than the shaped one: its counters are one index instead
of one per axis (``experiments/compile_draws.py`` measures both). The library draws its
multi-axis arrays through these.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = ["bernoulli", "lecun_normal", "uniform"]


def uniform(key: jax.Array, shape: tuple[int, ...], minval=0.0, maxval=1.0) -> jax.Array:
    """``jax.random.uniform(key, shape, minval=minval, maxval=maxval)``, bitwise."""
    flat = jax.random.uniform(key, (math.prod(shape),), minval=minval, maxval=maxval)
    return flat.reshape(shape)


def bernoulli(key: jax.Array, p, shape: tuple[int, ...]) -> jax.Array:
    """``jax.random.bernoulli(key, p, shape)`` for a scalar ``p``, bitwise."""
    return jax.random.bernoulli(key, p, (math.prod(shape),)).reshape(shape)


def lecun_normal(key: jax.Array, shape: tuple[int, ...], dtype=jnp.float32) -> jax.Array:
    """``jax.nn.initializers.lecun_normal()(key, shape, dtype)`` (Flax's default kernel
    initialiser), bitwise: a normal truncated to two standard deviations, scaled by the fan-in
    (``shape[-2]`` times the receptive field ``shape[:-2]``)."""
    fan_in = shape[-2] * math.prod(shape[:-2])
    variance = jnp.array(1.0 / fan_in, dtype=dtype)
    # The standard deviation of a standard normal truncated to (-2, 2).
    stddev = jnp.sqrt(variance) / jnp.array(0.87962566103423978, dtype)
    flat = jax.random.truncated_normal(key, -2, 2, (math.prod(shape),), dtype)
    return flat.reshape(shape) * stddev
