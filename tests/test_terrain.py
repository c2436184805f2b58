import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from excavator_jax.sim import terrain

CFG = terrain.TerrainConfig()
gen = jax.jit(terrain.generate_heightfield)


def test_heightfield_is_seeded_and_lunar_like():
    a, b, c = gen(1), gen(1), gen(2)
    assert a.shape == (CFG.rows, CFG.cols) and a.dtype == jnp.float32
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(np.abs(a) <= CFG.max_abs_height)
    assert float(a.max() - a.min()) > 0.1  # craters leave relief
    gx, gy = terrain.grid_xy(CFG)
    pad = np.hypot(gx, gy) < CFG.pad_radius
    np.testing.assert_allclose(np.asarray(a)[np.asarray(pad)], 0.0, atol=1e-6)


def test_crater_sizes_follow_the_power_law():
    d = np.concatenate([np.asarray(terrain._draw(s, CFG)[0]) for s in range(200)])
    assert d.min() >= CFG.min_diameter - 1e-5 and d.max() <= CFG.max_diameter + 1e-5
    # N(>D) ∝ D^-2: the fraction above 2·Dmin is about 1/4 (truncation makes it a bit less).
    frac = np.mean(d > 2 * CFG.min_diameter)
    assert 0.18 < frac < 0.28


@settings(max_examples=25, deadline=None)
@given(i=st.integers(0, CFG.rows - 1), j=st.integers(0, CFG.cols - 1))
def test_bilinear_query_hits_the_grid_nodes(i, j):
    h = gen(7)
    gx, gy = terrain.grid_xy(CFG)
    xy = jnp.stack([gx[i, j], gy[i, j]])
    assert float(terrain.height_at(h, xy, CFG)) == pytest.approx(float(h[i, j]), abs=1e-5)


def test_height_query_is_differentiable():
    h = gen(3)
    f = lambda xy: terrain.height_at(h, xy, CFG)
    xy = jnp.array([5.13, -4.27])
    g = jax.grad(f)(xy)
    eps = 1e-3
    fd = [(f(xy.at[k].add(eps)) - f(xy.at[k].add(-eps))) / (2 * eps) for k in range(2)]
    np.testing.assert_allclose(g, fd, rtol=1e-2, atol=1e-3)


def test_dem_round_trip_and_errors(tmp_path):
    dem = np.asarray(gen(5))
    path = tmp_path / "dem.npy"
    np.save(path, dem)
    np.testing.assert_array_equal(terrain.load_dem(str(path)), dem)
    with pytest.raises(ValueError, match="shape"):
        terrain.validate_dem(np.zeros((3, 3)))
    bad = dem.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        terrain.validate_dem(bad)
    with pytest.raises(ValueError, match="within"):
        terrain.validate_dem(dem + 5.0)
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match="dem"):
        terrain.load_dem(str(tmp_path / "junk.npy"))
