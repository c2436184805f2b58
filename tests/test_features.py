import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brute_force import brute_body_clearance

import excavator_jax as ex
from excavator_jax.agents.policy import random_policy
from excavator_jax.irl import features, scene_likelihood
from excavator_jax.irl.dataset import OBJECTS
from excavator_jax.irl.features import LookaheadConfig, _first_crossing
from excavator_jax.runs import demos as demos_lib
from excavator_jax.sim.collision import COLLIDERS
from excavator_jax.sim.env import ACTION_DIRECTIONS, hold_action

THETA = {"r": np.array([0.4, 0.6]), "gamma": np.array([0.6, 0.8]), "eta": 0.1}


@pytest.fixture(scope="module")
def small_demos(env, scenarios):
    """Four short random-policy episodes (the demos' own validity is checked in test_demos)."""
    return demos_lib.collect_demos(random_policy(), scenarios[:4], 0, env=env, progress=False)


def test_first_crossing_interpolates_and_caps():
    s = jnp.array([[2.0, 1.0, -1.0, -2.0], [1.0, 1.0, 1.0, 1.0], [-0.5, 1.0, 1.0, 1.0]])
    out = jax.jit(lambda s: _first_crossing(s, cap=4.0))(s)  # one program, not one an operation
    np.testing.assert_allclose(out, [1.5, 4.0, 0.0])


def test_first_crossing_is_differentiable_in_the_distances():
    s = jnp.array([2.0, 1.0, -1.0, -2.0])
    g = jax.jit(jax.grad(lambda x: _first_crossing(x, 4.0)))(s)
    # t = 1 + s1 / (s1 - s2): dt/ds1 = -s2/(s1-s2)^2 = 0.25, dt/ds2 = s1/(s1-s2)^2 = 0.25
    np.testing.assert_allclose(g, [0.0, 0.25, 0.25, 0.0], atol=1e-6)


def test_closed_form_and_mjx_lookahead_agree(env, scenarios):
    s = scenarios[1]
    q = jnp.asarray(s.start_qpos)
    a = jax.jit(lambda q: features.lookahead(env, q, s, 3, LookaheadConfig()))(q)
    b = jax.jit(lambda q: features.lookahead(env, q, s, 3, LookaheadConfig(kinematics="mjx")))(q)
    for x, y in zip(a, b):
        assert x.shape == (7, len(OBJECTS))
        # rtol: an arrival extrapolated over many decisions magnifies float32 round-off.
        np.testing.assert_allclose(x, y, atol=2e-4, rtol=1e-4)


#: ``features.lookahead`` compiled whole (eagerly it compiles each of its operations apart).
_lookahead = jax.jit(features.lookahead, static_argnums=0, static_argnames=("config", "objects"))


@pytest.mark.parametrize(
    "objects", [("rock", "dump"), ("joint_limits",), ("rover", "body", "truck")]
)
def test_a_lookahead_of_some_objects_is_the_full_one_on_those(env, scenarios, objects):
    """The agent asks only for its modules' objects: those columns are the full lookahead's
    (to float32 rounding: the two are programs of their own, whose fusions may round a last bit
    otherwise), the others NaN (never silently zero)."""
    s = scenarios[2]
    q = jnp.asarray(s.start_qpos)
    full = _lookahead(env, q, s, 5)
    some = _lookahead(env, q, s, 5, objects=objects)
    asked = np.array([o in objects for o in OBJECTS])
    for x, y in zip(full, some):
        np.testing.assert_allclose(np.asarray(y)[:, asked], np.asarray(x)[:, asked], rtol=1e-6)
        assert np.all(np.isnan(np.asarray(y)[:, ~asked]))


def test_spatial_distance_of_noop_is_the_current_distance(env, scenarios):
    s = scenarios[2]
    q = jnp.asarray(s.start_qpos)
    spatial, temporal = _lookahead(env, q, s, 0)
    bucket = ex.arm_points(q, env.arm)[3]
    poses = env.poses(s, env.config.decision_dt)
    rock = float(
        jnp.linalg.norm(bucket - poses.rock_centre) - poses.rock_radius - env.arm.bucket_radius
    )
    assert float(spatial[ex.NOOP, 0]) == pytest.approx(max(rock, 0.0), abs=1e-4)
    temporal = np.asarray(temporal)
    dump = OBJECTS.index("dump")
    assert np.all(temporal >= 0) and np.all(np.delete(temporal, dump, axis=1) <= 9.0)
    assert np.all(temporal[:, dump] <= LookaheadConfig().arrival_cap)
    # Moving towards the dump area shortens the spatial distance to it for some action.
    assert float(spatial[:, 2].min()) < float(spatial[ex.NOOP, 2])


def test_features_of_demos_shapes_in_one_call(env, small_demos):
    fd = features.features_of_demos(small_demos, env)
    e, t = small_demos.actions.shape
    k = len(OBJECTS)
    assert fd.spatial.shape == (e, t, 7, k) and fd.temporal.shape == (e, t, 7, k)
    assert np.all(np.isfinite(fd.spatial)) and np.all(np.isfinite(fd.temporal))
    np.testing.assert_array_equal(fd.valid, small_demos.valid)


def test_features_of_demos_equal_the_lookahead_at_sampled_timesteps(env, small_demos):
    """Each (episode, timestep) row of the dataset is the lookahead of that recorded state."""
    fd = features.features_of_demos(small_demos, env)
    config = LookaheadConfig()  # what features_of_demos uses (closed-form kinematics)
    one = jax.jit(lambda q, s, t: features.lookahead(env, q, s, t, config))
    rng = np.random.default_rng(4)
    episode, step = np.nonzero(small_demos.valid)
    for i in rng.choice(episode.size, size=6, replace=False):
        e, t = int(episode[i]), int(step[i])
        spatial, temporal = one(
            jnp.asarray(small_demos.qpos[e, t]), small_demos.scenarios[e], jnp.int32(t)
        )
        np.testing.assert_allclose(fd.spatial[e, t], spatial, atol=1e-5, err_msg=f"{e}, {t}")
        # the dump area's arrival is extrapolated (up to 150 decisions): float32, relative 1e-4
        np.testing.assert_allclose(
            fd.temporal[e, t], temporal, rtol=1e-4, atol=1e-5, err_msg=f"{e}, {t}"
        )
    # Padding rows stay zero.
    assert not np.any(fd.spatial[~small_demos.valid]) and not np.any(fd.temporal[~fd.valid])


def test_scene_gradient_matches_finite_differences(env, small_demos):

    from excavator_jax.irl.modules import Module

    # Spatial obstacle distances: the bucket-to-rock distance moves smoothly with the rock.
    modules = (
        Module("obstacle_avoidance", ("rock", "rover"), -1.0, "spatial"),
        Module("targeted_placement", ("dump",), 1.0, "spatial"),
    )
    with jax.enable_x64(True):
        f = scene_likelihood.make_scene_log_likelihood(small_demos, THETA, modules, env=env)
        rock = jnp.asarray(small_demos.scenarios.rock_xy, jnp.float64)
        speed = jnp.asarray(small_demos.scenarios.rover_speed, jnp.float64)

        def fn(r, v):
            return f({"rock_xy": r, "rover_speed": v})

        # One program for the value and the gradient; the finite differences read its value.
        value_and_grad = jax.jit(jax.value_and_grad(fn, (0, 1)))
        fj = lambda r, v: value_and_grad(r, v)[0]
        _, (g_rock, g_speed) = value_and_grad(rock, speed)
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


def test_scene_likelihood_without_overrides_is_the_fits_likelihood(env, small_demos):
    """The scene likelihood (one row per recorded decision) at the demonstrations' own scene is
    the likelihood the fit samples (``likelihood.make_log_likelihood`` of ``features_of_demos``)."""
    from excavator_jax.irl import likelihood

    dataset = features.features_of_demos(small_demos, env, features.LookaheadConfig())
    fit_value = likelihood.make_log_likelihood(dataset)(THETA)
    scene = scene_likelihood.make_scene_log_likelihood(
        small_demos, THETA, env=env, config=features.LookaheadConfig()
    )
    assert float(scene({})) == pytest.approx(float(fit_value), rel=1e-5)
    assert np.sum(small_demos.valid) < small_demos.valid.size  # padding there is left out


def _first_crossing_loop(s, cap):
    """The temporal distance's rule written as a loop: the interpolated first step at or below 0."""
    if s[0] <= 0:
        return 0.0
    for k in range(1, len(s)):
        if s[k] <= 0:
            return k - 1 + s[k - 1] / (s[k - 1] - s[k])
    return cap


@pytest.fixture(scope="module")
def sampled_lookaheads(env, scenarios):
    """Lookahead features at 24 random states, many of them near a joint end or the tracks."""
    rng = np.random.default_rng(5)
    a = env.arm
    q = rng.uniform(a.joint_lower, a.joint_upper, size=(24, 3)).astype(np.float32)
    q[:8, 1] = rng.uniform(a.joint_lower[1], a.joint_lower[1] + 0.2, 8)  # the boom near its minimum
    q[8:16, 2] = rng.uniform(a.joint_upper[2] - 0.2, a.joint_upper[2], 8)  # the stick near its end
    t = rng.integers(0, 100, 24)
    idx = np.arange(24) % len(scenarios)
    batch = scenarios[idx]
    fn = jax.jit(jax.vmap(lambda qq, s, tt: features.lookahead(env, qq, s, tt)))
    spatial, temporal = fn(jnp.asarray(q), batch, jnp.asarray(t))
    return q, np.asarray(spatial), np.asarray(temporal)


def test_joint_limit_distances_equal_a_brute_force_rollout(env, sampled_lookaheads):
    q, spatial, temporal = sampled_lookaheads
    k = OBJECTS.index("joint_limits")
    cfg = LookaheadConfig()
    lo, hi = np.asarray(env.arm.joint_lower), np.asarray(env.arm.joint_upper)
    speed = np.asarray(env.arm.joint_speed)
    dt = env.config.decision_dt
    fine = 1000  # sub-steps per decision of the dense rollout
    for i in range(len(q)):
        for a in range(ex.NUM_ACTIONS):
            v = np.asarray(ACTION_DIRECTIONS[a]) * speed
            end = np.clip(q[i] + v * cfg.horizon * dt, lo, hi)
            margins = [min(end[j] - lo[j], hi[j] - end[j]) for j in range(3)]
            assert spatial[i, a, k] == pytest.approx(min(margins), abs=1e-5)
            # The temporal rule on the commanded angles at the lookahead's steps ...
            steps = [q[i] + v * (n * dt) for n in range(cfg.horizon + 1)]
            signed = [min(min(p[j] - lo[j], hi[j] - p[j]) for j in range(3)) for p in steps]
            assert temporal[i, a, k] == pytest.approx(
                _first_crossing_loop(signed, cfg.cap), abs=1e-4
            )
            # ... is within a decision of the dense rollout's first step out of range.
            times = np.arange(cfg.horizon * fine + 1) / fine  # decisions
            out = np.flatnonzero(
                np.any((q[i] + v * (times[:, None] * dt) < lo), -1)
                | np.any(q[i] + v * (times[:, None] * dt) > hi, -1)
            )
            dense = cfg.cap if out.size == 0 else times[out[0]]
            assert abs(temporal[i, a, k] - dense) <= 1.0 + 1 / fine, (i, a)
    assert (temporal[..., k] < cfg.cap).any() and (spatial[..., k] == 0).any()


def test_body_distances_equal_a_brute_force_clearance(env, scenarios, sampled_lookaheads):
    q, spatial, temporal = sampled_lookaheads
    k = OBJECTS.index("body")
    cfg = LookaheadConfig()
    for i in range(0, len(q), 3):
        for a in range(ex.NUM_ACTIONS):
            steps = np.arange(cfg.horizon + 1)
            path, _ = ex.hold_action(env, jnp.asarray(q[i]), jnp.full(steps.shape, a), steps)
            clear = [brute_body_clearance(env, np.asarray(p)) for p in path]
            assert spatial[i, a, k] == pytest.approx(max(clear[-1], 0.0), abs=1e-4)
            want = _first_crossing_loop(clear, cfg.cap)
            assert temporal[i, a, k] == pytest.approx(want, abs=1e-3), (i, a)
    assert (temporal[..., k] < cfg.cap).any()


def test_truck_and_arrival_distances_equal_a_brute_force_computation(env, scenarios):
    from brute_force import brute_dump_distance, brute_truck_clearance

    cfg = LookaheadConfig()
    rng = np.random.default_rng(9)
    a = env.arm
    truck, dump = OBJECTS.index("truck"), OBJECTS.index("dump")
    fn = jax.jit(lambda qq, s: features.lookahead(env, qq, s, 0))
    steps = np.arange(cfg.horizon + 1)
    arrivals = []
    for i in range(6):
        s = scenarios[i]
        q = rng.uniform(a.joint_lower, a.joint_upper).astype(np.float32)
        q[0] = float(np.arctan2(*np.asarray(s.truck_xy)[::-1])) + rng.normal(0, 0.3)  # facing it
        spatial, temporal = map(np.asarray, fn(jnp.asarray(q), s))
        for act in range(ex.NUM_ACTIONS):
            path, _ = ex.hold_action(env, jnp.asarray(q), jnp.full(steps.shape, act), steps)
            path = np.asarray(path)
            clear = [brute_truck_clearance(env, p, s) for p in path]
            assert spatial[act, truck] == pytest.approx(max(clear[-1], 0.0), abs=1e-4)
            assert temporal[act, truck] == pytest.approx(
                _first_crossing_loop(clear, cfg.cap), abs=1e-3
            )
            gap = [brute_dump_distance(env, p, s) for p in path]
            want = _first_crossing_loop(gap, cfg.cap)
            if want == cfg.cap:  # not within the lookahead: extrapolated at the last closing speed
                closing = gap[-2] - gap[-1]
                want = (
                    min(cfg.horizon + gap[-1] / closing, cfg.arrival_cap)
                    if closing > 0
                    else cfg.arrival_cap
                )
            assert temporal[act, dump] == pytest.approx(want, rel=1e-3, abs=1e-3), (i, act)
            arrivals.append(want)
    assert any(cfg.cap < x < cfg.arrival_cap for x in arrivals)  # extrapolations were checked


def test_a_contact_margin_brings_each_colliders_crossing_forward(env, scenarios):
    # With a margin, a collider's temporal distance is the first crossing of its clearance less
    # the margin along the lookahead's poses (the environment's own clearances); the dump area's
    # and the joint limits' are the plain lookahead's.
    margin, horizon = 0.3, LookaheadConfig().horizon
    rng = np.random.default_rng(11)
    a = env.arm
    q = rng.uniform(a.joint_lower, a.joint_upper, size=(12, 3)).astype(np.float32)
    t = rng.integers(0, 100, 12)
    batch = scenarios[np.arange(12) % len(scenarios)]

    def both(qq, s, tt):
        config = LookaheadConfig(contact_margin=margin)
        return features.lookahead(env, qq, s, tt)[1], features.lookahead(env, qq, s, tt, config)[1]

    plain, near = map(np.asarray, jax.jit(jax.vmap(both))(jnp.asarray(q), batch, jnp.asarray(t)))

    @jax.jit
    def clearances(qq, s, tt):
        steps = jnp.arange(horizon + 1, dtype=jnp.float32)
        poses = hold_action(env, qq, jnp.arange(7)[:, None], steps[None, :])[0]  # (A, H+1, 3)
        times = (tt + steps) * env.config.decision_dt
        return env.clearances(poses, s, env.terrain_heights(s), times)  # (A, H+1, COLLIDERS)

    changed = 0
    for i in range(len(q)):
        clear = np.asarray(clearances(jnp.asarray(q[i]), batch[i], t[i]))
        for name in ("rock", "rover", "truck", "body"):
            k, c = OBJECTS.index(name), clear[..., COLLIDERS.index(name)]
            for action in range(7):
                expected = _first_crossing_loop(c[action] - margin, horizon + 1.0)
                assert near[i, action, k] == pytest.approx(expected, abs=1e-3)
            changed += int(np.sum(near[i, :, k] < plain[i, :, k] - 1e-6))
        for name in ("dump", "joint_limits"):
            k = OBJECTS.index(name)
            np.testing.assert_array_equal(near[i, :, k], plain[i, :, k])
    assert changed >= 5  # the margin moved some crossings forward


def test_the_lookahead_records_its_rollout_and_older_fits_read_kinematic():
    stored = features.lookahead_to_dict(LookaheadConfig(rollout="dynamic"))
    assert stored["rollout"] == "dynamic"
    assert features.lookahead_from_dict(stored).rollout == "dynamic"
    del stored["rollout"]  # a fit written before the dynamic rollout existed
    assert features.lookahead_from_dict(stored).rollout == "kinematic"
    with pytest.raises(ex.InputError, match="lookahead.rollout: expected one of kinematic"):
        features.lookahead_from_dict(dict(stored, rollout="hydraulic"))
    with pytest.raises(ex.InputError, match="lookahead: expected one of kinematic, dynamic"):
        LookaheadConfig(rollout="exact")


def test_a_lookahead_without_a_contact_margin_reads_as_none():
    stored = features.lookahead_to_dict(LookaheadConfig(contact_margin=0.05))
    assert features.lookahead_from_dict(stored).contact_margin == 0.05
    del stored["contact_margin"]  # a fit written before the margin existed
    assert features.lookahead_from_dict(stored) == LookaheadConfig()
    for bad in (-0.1, 1.0, True, "0.1"):
        with pytest.raises(ex.InputError, match="contact_margin"):
            features.lookahead_from_dict(dict(stored, contact_margin=bad))
