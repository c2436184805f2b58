"""``draws``: flat draws reshaped are JAX's draws of the shapes, bit for bit."""

import jax
import numpy as np

from excavator_jax.core import rng
from excavator_jax.sim import terrain

#: Shapes and ranges the library draws through ``draws`` (the synthetic distances and the
#: terrain's crater centres and roughness modes) and a few more.
_TERRAIN = terrain.TerrainConfig()
UNIFORM_CASES = (
    ((3, 5, 7, 3), 0.0, 5.0),
    ((4, 6, 7), 0.0, 1.0),
    ((_TERRAIN.num_craters, 2), -_TERRAIN.half_extent, _TERRAIN.half_extent),
    ((2, _TERRAIN.roughness_modes), 0.3, 2.0),
    ((9,), 0.0, 8.0),
)


def test_a_flat_uniform_draw_is_jax_s_shaped_draw():
    key = jax.random.key(7)
    for shape, lo, hi in UNIFORM_CASES:
        shaped = jax.jit(jax.random.uniform, static_argnums=1)(key, shape, minval=lo, maxval=hi)
        flat = jax.jit(rng.uniform, static_argnums=1)(key, shape, minval=lo, maxval=hi)
        assert flat.shape == shape
        np.testing.assert_array_equal(np.asarray(flat), np.asarray(shaped))


def test_a_flat_bernoulli_draw_is_jax_s_shaped_draw():
    key = jax.random.key(3)
    for shape, p in (((16, 9), 0.7), ((2, 3, 5), 0.1)):
        shaped = jax.jit(jax.random.bernoulli, static_argnums=2)(key, p, shape)
        flat = jax.jit(rng.bernoulli, static_argnums=2)(key, p, shape)
        np.testing.assert_array_equal(np.asarray(flat), np.asarray(shaped))
        assert flat.any() and not flat.all()


def test_flat_lecun_kernels_are_flax_s_default_kernels():
    """BC's layers draw Flax's default kernels flat: the same weights, bit for bit."""
    from flax import nnx

    key = jax.random.key(5)
    for shape in ((18, 64), (256, 256), (64, 7), (3, 4, 5)):
        theirs = jax.jit(nnx.initializers.lecun_normal(), static_argnums=1)(key, shape)
        mine = jax.jit(rng.lecun_normal, static_argnums=1)(key, shape)
        np.testing.assert_array_equal(np.asarray(mine), np.asarray(theirs))
    # Eagerly too (a template's random initialisation runs op by op).
    np.testing.assert_array_equal(
        np.asarray(rng.lecun_normal(key, (18, 64))),
        np.asarray(nnx.initializers.lecun_normal()(key, (18, 64))),
    )
    layer = nnx.Linear(18, 64, rngs=nnx.Rngs(params=3))
    flat = nnx.Linear(18, 64, kernel_init=rng.lecun_normal, rngs=nnx.Rngs(params=3))
    np.testing.assert_array_equal(np.asarray(flat.kernel[...]), np.asarray(layer.kernel[...]))
