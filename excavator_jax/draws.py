"""Random draws of shaped arrays, drawn flat: the same bits as JAX's, less to compile.

JAX's counter-based generator numbers an array's elements in row-major order, so a draw of
``math.prod(shape)`` elements reshaped to ``shape`` is, bit for bit, the draw of ``shape``. XLA's
CPU backend compiles the flat draw several times faster than the shaped one (its counters are one
index instead of one per axis): a uniform draw of 64 × 50 × 7 × 3 floats compiles in about 0.25 s
against 1.3 s. The library draws its standalone programs' multi-axis arrays through these.
"""

from __future__ import annotations

import math

import jax

__all__ = ["bernoulli", "uniform"]


def uniform(key: jax.Array, shape: tuple[int, ...], minval=0.0, maxval=1.0) -> jax.Array:
    """``jax.random.uniform(key, shape, minval=minval, maxval=maxval)``, bitwise."""
    flat = jax.random.uniform(key, (math.prod(shape),), minval=minval, maxval=maxval)
    return flat.reshape(shape)


def bernoulli(key: jax.Array, p, shape: tuple[int, ...]) -> jax.Array:
    """``jax.random.bernoulli(key, p, shape)`` for a scalar ``p``, bitwise."""
    return jax.random.bernoulli(key, p, (math.prod(shape),)).reshape(shape)
