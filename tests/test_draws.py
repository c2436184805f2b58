"""``draws``: flat draws reshaped are JAX's draws of the shapes, bit for bit."""

import jax
import numpy as np

from excavator_jax import draws, terrain

#: Shapes and ranges the library draws through ``draws`` (the synthetic distances and the
#: terrain's crater centres and roughness modes) and a few more.
UNIFORM_CASES = (
    ((3, 5, 7, 3), 0.0, 5.0),
    ((4, 6, 7), 0.0, 1.0),
    ((terrain.TerrainConfig().num_craters, 2), -12.0, 12.0),
    ((2, terrain.TerrainConfig().roughness_modes), 0.3, 2.0),
    ((9,), 0.0, 8.0),
)


def test_a_flat_uniform_draw_is_jax_s_shaped_draw():
    key = jax.random.key(7)
    for shape, lo, hi in UNIFORM_CASES:
        shaped = jax.jit(jax.random.uniform, static_argnums=1)(key, shape, minval=lo, maxval=hi)
        flat = jax.jit(draws.uniform, static_argnums=1)(key, shape, minval=lo, maxval=hi)
        assert flat.shape == shape
        np.testing.assert_array_equal(np.asarray(flat), np.asarray(shaped))


def test_a_flat_bernoulli_draw_is_jax_s_shaped_draw():
    key = jax.random.key(3)
    for shape, p in (((16, 9), 0.7), ((2, 3, 5), 0.1)):
        shaped = jax.jit(jax.random.bernoulli, static_argnums=2)(key, p, shape)
        flat = jax.jit(draws.bernoulli, static_argnums=2)(key, p, shape)
        np.testing.assert_array_equal(np.asarray(flat), np.asarray(shaped))
        assert flat.any() and not flat.all()
