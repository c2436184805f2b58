import jax
import jax.numpy as jnp
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax import demos as demos_lib
from excavator_jax import features, policies
from excavator_jax.dataset import OBJECTS
from excavator_jax.features import LookaheadConfig, _first_crossing

THETA = {"r": np.array([0.4, 0.6]), "gamma": np.array([0.6, 0.8]), "eta": 0.1}


@pytest.fixture(scope="module")
def small_demos(env, scenarios):
    """Four short random-policy episodes (the demos' own validity is checked in test_demos)."""
    return demos_lib.collect_demos(
        policies.random_policy(), scenarios[:4], 0, env=env, progress=False
    )


def test_first_crossing_interpolates_and_caps():
    s = jnp.array([[2.0, 1.0, -1.0, -2.0], [1.0, 1.0, 1.0, 1.0], [-0.5, 1.0, 1.0, 1.0]])
    out = _first_crossing(s, cap=4.0)
    np.testing.assert_allclose(out, [1.5, 4.0, 0.0])


def test_first_crossing_is_differentiable_in_the_distances():
    s = jnp.array([2.0, 1.0, -1.0, -2.0])
    g = jax.grad(lambda x: _first_crossing(x, 4.0))(s)
    # t = 1 + s1 / (s1 - s2): dt/ds1 = -s2/(s1-s2)^2 = 0.25, dt/ds2 = s1/(s1-s2)^2 = 0.25
    np.testing.assert_allclose(g, [0.0, 0.25, 0.25, 0.0], atol=1e-6)


def test_closed_form_and_mjx_lookahead_agree(env, scenarios):
    s = scenarios[1]
    q = jnp.asarray(s.start_qpos)
    a = jax.jit(lambda q: features.lookahead(env, q, s, 3, LookaheadConfig()))(q)
    b = jax.jit(lambda q: features.lookahead(env, q, s, 3, LookaheadConfig(kinematics="mjx")))(q)
    for x, y in zip(a, b):
        assert x.shape == (7, len(OBJECTS))
        np.testing.assert_allclose(x, y, atol=2e-4)


def test_spatial_distance_of_noop_is_the_current_distance(env, scenarios):
    s = scenarios[2]
    q = jnp.asarray(s.start_qpos)
    spatial, temporal = features.lookahead(env, q, s, 0)
    bucket = ex.arm_points(q, env.arm)[3]
    poses = env.poses(s, env.config.decision_dt)
    rock = float(
        jnp.linalg.norm(bucket - poses.rock_centre) - poses.rock_radius - env.arm.bucket_radius
    )
    assert float(spatial[ex.NOOP, 0]) == pytest.approx(max(rock, 0.0), abs=1e-4)
    assert np.all(np.asarray(temporal) >= 0) and np.all(np.asarray(temporal) <= 9.0)
    # Moving towards the dump area shortens the spatial distance to it for some action.
    assert float(spatial[:, 2].min()) < float(spatial[ex.NOOP, 2])


def test_features_of_demos_shapes_in_one_call(env, small_demos):
    fd = features.features_of_demos(small_demos, env)
    e, t = small_demos.actions.shape
    assert fd.spatial.shape == (e, t, 7, 3) and fd.temporal.shape == (e, t, 7, 3)
    assert np.all(np.isfinite(fd.spatial)) and np.all(np.isfinite(fd.temporal))
    np.testing.assert_array_equal(fd.valid, small_demos.valid)


def test_features_of_demos_equal_the_lookahead_at_sampled_timesteps(env, small_demos):
    """Each (episode, timestep) row of the dataset is the lookahead of that recorded state."""
    fd = features.features_of_demos(small_demos, env)
    config = LookaheadConfig(kinematics="mjx")  # what features_of_demos uses
    one = jax.jit(lambda q, s, t: features.lookahead(env, q, s, t, config))
    rng = np.random.default_rng(4)
    episode, step = np.nonzero(small_demos.valid)
    for i in rng.choice(episode.size, size=6, replace=False):
        e, t = int(episode[i]), int(step[i])
        spatial, temporal = one(
            jnp.asarray(small_demos.qpos[e, t]), small_demos.scenarios[e], jnp.int32(t)
        )
        np.testing.assert_allclose(fd.spatial[e, t], spatial, atol=1e-5, err_msg=f"{e}, {t}")
        np.testing.assert_allclose(fd.temporal[e, t], temporal, atol=1e-5, err_msg=f"{e}, {t}")
    # Padding rows stay zero.
    assert not np.any(fd.spatial[~small_demos.valid]) and not np.any(fd.temporal[~fd.valid])


def test_scene_gradient_matches_finite_differences(env, small_demos):

    from excavator_jax.modules import Module

    # Spatial obstacle distances: the bucket-to-rock distance moves smoothly with the rock.
    modules = (
        Module("obstacle_avoidance", ("rock", "rover"), -1.0, "spatial"),
        Module("targeted_placement", ("dump",), 1.0, "spatial"),
    )
    with jax.enable_x64(True):
        f = features.make_scene_log_likelihood(small_demos, THETA, modules, env=env)
        rock = jnp.asarray(small_demos.scenarios.rock_xy, jnp.float64)
        speed = jnp.asarray(small_demos.scenarios.rover_speed, jnp.float64)

        def fn(r, v):
            return f({"rock_xy": r, "rover_speed": v})

        fj = jax.jit(fn)
        g_rock, g_speed = jax.jit(jax.grad(fn, (0, 1)))(rock, speed)
        assert np.all(np.isfinite(g_rock)) and np.all(np.isfinite(g_speed))
        rng = np.random.default_rng(0)
        direction = rng.normal(size=rock.shape)
        direction /= np.linalg.norm(direction)
        eps = 1e-4
        fd = (fj(rock + eps * direction, speed) - fj(rock - eps * direction, speed)) / (2 * eps)
        analytic = float(jnp.sum(g_rock * direction))
        assert abs(analytic) > 1e-2  # the rock matters to the likelihood
        assert analytic == pytest.approx(float(fd), rel=1e-3)
        fd_speed = (fj(rock, speed + eps) - fj(rock, speed - eps)) / (2 * eps)
        assert float(jnp.sum(g_speed)) == pytest.approx(float(fd_speed), rel=1e-3, abs=1e-4)
    with pytest.raises(ValueError, match="unknown"):
        f({"gravity": 1.0})
