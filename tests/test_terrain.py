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


def test_a_host_seed_past_int32_is_its_uint32():
    """The queries are jitted: a Python seed of ``2**31`` or more (the scenarios' seeds are
    ``uint32``) reaches the draw as the same ``uint32`` a device seed is."""
    big = 2**32 - 5
    np.testing.assert_array_equal(
        terrain.generate_heightfield(big), terrain.generate_heightfield(jnp.uint32(big))
    )
    x, y = np.float32(6.0), np.float32(-5.0)
    assert float(terrain.terrain_height(big, x, y)) == float(
        terrain.terrain_height(jnp.uint32(big), x, y)
    )


def test_crater_sizes_follow_the_power_law():
    d = np.concatenate([np.asarray(terrain._draw(s, CFG)[0]) for s in range(200)])
    assert d.min() >= CFG.min_diameter - 1e-5 and d.max() <= CFG.max_diameter + 1e-5
    # N(>D) ∝ D^-2: the fraction above 2·Dmin is about 1/4 (truncation makes it a bit less).
    frac = np.mean(d > 2 * CFG.min_diameter)
    assert 0.18 < frac < 0.28


@settings(max_examples=25, deadline=None)
@given(i=st.integers(0, CFG.rows - 1), j=st.integers(0, CFG.cols - 1))
def test_height_query_hits_the_grid_nodes(i, j):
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


def test_heights_lie_on_mujoco_s_triangles():
    """Between the nodes the surface is the two triangles of each cell split along the diagonal
    from its node (row, col) to (row + 1, col + 1), as MuJoCo's heightfield collider builds it:
    at the cell's centre the height is the diagonal's midpoint, not the four nodes' mean."""
    h = gen(4)
    gx, gy = terrain.grid_xy(CFG)
    i, j = 20, 31
    centre = jnp.stack([(gx[i, j] + gx[i, j + 1]) / 2, (gy[i, j] + gy[i + 1, j]) / 2])
    diagonal = (h[i, j] + h[i + 1, j + 1]) / 2
    assert float(terrain.height_at(h, centre, CFG)) == pytest.approx(float(diagonal), abs=1e-5)
    # A quarter of the way along each axis from the node: on the triangle with fu >= fv.
    quarter = jnp.stack(
        [gx[i, j] + 0.5 * (gx[i, j + 1] - gx[i, j]), gy[i, j] + 0.25 * (gy[i + 1, j] - gy[i, j])]
    )
    on_lower = h[i, j] + 0.5 * (h[i, j + 1] - h[i, j]) + 0.25 * (h[i + 1, j + 1] - h[i, j + 1])
    assert float(terrain.height_at(h, quarter, CFG)) == pytest.approx(float(on_lower), abs=1e-5)


def test_ground_distance_is_exact_over_a_plane_and_a_bound_elsewhere():
    """Over a tilted plane the bound is the distance to the plane (to the flatness's rounding);
    over a generated terrain it exceeds neither the vertical gap nor the distance to any grid
    node, both points of the surface (``tests/test_geometry_vs_mujoco.py`` checks it against
    MuJoCo's distances)."""
    gx, gy = terrain.grid_xy(CFG)
    slope = (0.2, -0.1)
    plane = (slope[0] * gx + slope[1] * gy).astype(jnp.float32)
    flat = terrain.flatness(plane, CFG)
    x, y, z = jnp.float32(1.3), jnp.float32(-2.2), jnp.float32(0.9)
    want = (z - slope[0] * x - slope[1] * y) / np.sqrt(1 + slope[0] ** 2 + slope[1] ** 2)
    got = terrain.ground_distance(plane, flat, x, y, z, CFG)
    assert float(got) == pytest.approx(float(want), rel=1 / terrain.FLATNESS_STEPS)
    assert float(got) <= float(want) + 1e-6
    h = gen(2)
    flat = terrain.flatness(h, CFG)
    rng = np.random.default_rng(0)
    p = rng.uniform([-9, -9, 0.0], [9, 9, 0.8], size=(256, 3)).astype(np.float32)
    p[:, 2] += np.asarray(terrain.height_at(h, jnp.asarray(p[:, :2]), CFG))
    bound = np.asarray(
        terrain.ground_distance(h, flat, *(jnp.asarray(p[:, k]) for k in range(3)), CFG)
    )
    nodes = np.stack([np.asarray(gx).ravel(), np.asarray(gy).ravel(), np.asarray(h).ravel()], -1)
    to_nodes = np.min(np.linalg.norm(p[:, None, :] - nodes[None], axis=-1), -1)
    assert np.all(bound <= to_nodes + 1e-5)
    assert np.all(
        bound <= p[:, 2] - np.asarray(terrain.height_at(h, jnp.asarray(p[:, :2]), CFG)) + 1e-6
    )
