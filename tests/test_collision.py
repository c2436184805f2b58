"""Self-collision: the body collider against a brute-force computation, and its events in ``env``."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brute_force import brute_body_clearance

import excavator_jax as ex
from excavator_jax.sim import boxes, collision, distance
from excavator_jax.sim.collision import ARM_PARTS, BODY_CAB_FROM, BODY_TRACKS_FROM, COLLIDERS

BODY = COLLIDERS.index("body")


def joint_grid(env, n=41):
    a = env.arm
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(a.joint_lower, a.joint_upper)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)


def test_body_clearance_equals_the_brute_force_one(env):
    rng = np.random.default_rng(0)
    a = env.arm
    q = rng.uniform(a.joint_lower, a.joint_upper, size=(64, 3)).astype(np.float32)
    q[:32, 1] = rng.uniform(a.joint_lower[1], 0.1, 32)  # boom low: often in the tracks
    clearance = jax.jit(lambda q: collision.body_clearance(ex.arm_points(q, a), a, env.objects))
    mine = np.asarray(clearance(jnp.asarray(q)))
    theirs = np.array([brute_body_clearance(env, qq) for qq in q])
    np.testing.assert_allclose(mine, theirs, atol=1e-4)
    assert (mine < 0).any() and (mine > 0).any()


def test_what_the_body_collider_skips_and_what_it_can_reach(env):
    """The boom's foot pin sits in the cab at every pose, and the boom is hinged to the cab, so
    they are not checked against it; within the ranges the tracks can be hit, the cab cannot."""
    q = jnp.asarray(joint_grid(env))
    a, cab_half = env.arm, env.objects.cab_box[1]

    @jax.jit
    def clearances(q):
        points = ex.arm_points(q, a)
        swing = q[:, 0]
        centre = jnp.asarray(a.cab_origin) + collision.rotate_z(
            jnp.asarray(env.objects.cab_box[0]), swing
        )
        local = boxes.in_frame(points, centre, jnp.cos(swing), jnp.sin(swing))
        base, elbow, tip, bucket = boxes.points_of(local)

        def boom_from(fraction):  # the boom's capsule beyond a fraction of its length
            foot = tuple(p + fraction * (e - p) for p, e in zip(base, elbow))
            return distance.segment_box_sdf(foot, elbow, cab_half) - a.boom_radius

        stick = distance.segment_box_sdf(elbow, tip, cab_half) - a.stick_radius
        to_cab = {
            "foot": distance.point_box_sdf(*base, cab_half),
            "boom": boom_from(BODY_TRACKS_FROM),
            "boom_beyond_a_quarter": boom_from(0.25),
            "stick_and_bucket": jnp.minimum(
                stick, distance.point_box_sdf(*bucket, cab_half) - a.bucket_radius
            ),
        }
        return to_cab, collision.body_clearance(points, a, env.objects)

    to_cab, body = clearances(q)
    assert float(jnp.max(to_cab["foot"])) < 0  # the foot pin: inside the cab
    # Beyond its foot the boom clears the cab, but by less than the mask's margin.
    assert 0 < float(jnp.min(to_cab["boom"])) < float(jnp.max(to_cab["boom"])) < 0.2
    assert float(jnp.min(to_cab["boom_beyond_a_quarter"])) > 0.6
    assert float(jnp.min(to_cab["stick_and_bucket"])) > 1.0  # the cab is out of their reach
    assert ARM_PARTS[BODY_CAB_FROM:] == ("stick", "bucket")
    assert float(jnp.mean(body < 0)) > 0.05  # the boom low over the tracks, the bucket folded in
    assert float(jnp.max(jnp.where(body < 0, q[:, 1], -9.0))) < 0.05  # only with the boom low


def test_start_poses_keep_clear_of_the_body(env):
    """Every LHS start pose is far from the machine: adding the collider changed no scenario."""
    train, _ = ex.paper_split(0)
    points = ex.arm_points(jnp.asarray(train.start_qpos), env.arm)
    assert float(jnp.min(collision.body_clearance(points, env.arm, env.objects))) > 0.5


@pytest.fixture(scope="module")
def boom_down_run(scenarios):
    """Boom down from a folded pose over the back of the tracks, the machine on a bench 1 m above
    the ground around it (on the generated terrain's flat pad the bucket meets the ground first),
    under two mask variants."""
    env = ex.make_env(dem=np.full((48, 48), -1.0, np.float32))
    scenario = scenarios[2].replace(start_qpos=np.array([3.0, 0.25, -2.5], np.float32))
    down = ex.ACTIONS.index("boom_down")
    step = jax.jit(env.step)

    def run(mask):
        state = jax.jit(lambda s: env.reset(s, mask=mask))(scenario)
        states = [state]
        for _ in range(24):
            state = step(state, jnp.where(state.allowed[down], down, ex.NOOP))
            states.append(state)
        return states

    return env, scenario, {m: run(m) for m in ("limits", "oracle")}


def test_self_collision_fires_where_the_geometry_says(boom_down_run):
    env, scenario, runs = boom_down_run
    states = runs["limits"]
    collided = np.array([bool(s.collided_with[BODY]) for s in states])
    assert collided.any() and not collided[0]
    first = int(np.argmax(collided))
    assert not any(bool(s.collided_with[i]) for s in states for i in range(BODY))
    # The env checks at its substeps: the body clearance is negative at the end of the decision
    # that set the flag (the joint angles there), and positive at the start of it.
    clearances = jax.jit(env.clearances)
    clear = lambda s: float(clearances(s.qpos, scenario, s.heights, env.time_s(s))[BODY])
    assert clear(states[first]) < 0 < clear(states[first - 1])
    assert clear(states[first]) == pytest.approx(
        brute_body_clearance(env, states[first].qpos), abs=1e-4
    )
    assert bool(states[first].done) and not bool(states[first].success)


def test_the_oracle_mask_keeps_the_arm_off_its_body(boom_down_run):
    _, _, runs = boom_down_run
    states = runs["oracle"]
    assert not any(bool(s.collided) for s in states)
    down = ex.ACTIONS.index("boom_down")
    assert not bool(states[-1].allowed[down])  # boom down is refused above the tracks


def test_segment_box_sdf_is_the_smallest_signed_distance_along_the_segment():
    """The closed form against a search along the segment, for segments outside, crossing and
    inside a box, some parallel to its faces; and its gradient against finite differences."""
    from brute_force import segment_box_distance

    rng = np.random.default_rng(3)
    half = np.array([1.0, 0.75, 0.5])
    a = rng.normal(size=(160, 3)) * 1.2
    b = a + rng.normal(size=(160, 3)) * rng.choice([0.05, 1.0, 3.0], size=(160, 1))
    b[:20, 1:] = a[:20, 1:]  # along x
    b[20:40, 2] = a[20:40, 2]  # in a horizontal plane
    a[40:60] *= 0.2  # inside
    b[40:60] = a[40:60] + rng.normal(size=(20, 3)) * 0.2
    f = jax.jit(lambda a, b: distance.segment_box_sdf(tuple(a.T), tuple(b.T), half))
    mine = np.asarray(f(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)))
    want = [segment_box_distance(p, q, np.zeros(3), np.eye(3), half) for p, q in zip(a, b)]
    np.testing.assert_allclose(mine, want, atol=1e-5)
    assert (mine < 0).sum() >= 20 and (mine > 0).sum() >= 60
    total = lambda ab: jnp.sum(f(ab[0], ab[1]))
    ab = jnp.asarray(np.stack([a[60:80], b[60:80]]), jnp.float32)
    grad = np.asarray(jax.grad(total)(ab))
    eps = 1e-3
    for idx in [(0, 3, 0), (1, 5, 2), (0, 11, 1), (1, 17, 0)]:
        fd = (total(ab.at[idx].add(eps)) - total(ab.at[idx].add(-eps))) / (2 * eps)
        assert grad[idx] == pytest.approx(float(fd), abs=2e-2), idx


def _one_check_pair_by_pair(check, a):
    """A box check's clearance the way it was computed before the stacking: one distance call
    per capsule and per bucket."""
    base, elbow, tip, bucket = boxes.points_of(check.local)
    t = check.boom_from
    foot = tuple(p + t * (e - p) for p, e in zip(base, elbow))
    values = {
        "boom": distance.segment_box_sdf(foot, elbow, check.half) - a.boom_radius,
        "stick": distance.segment_box_sdf(elbow, tip, check.half) - a.stick_radius,
        "bucket": distance.point_box_sdf(*bucket, check.half) - a.bucket_radius,
    }
    return functools.reduce(jnp.minimum, [values[name] for name in check.parts])


def test_boxes_checked_in_one_stacked_call_equal_one_call_per_pair(env):
    """``box_checks_clearance`` stacks every check's capsules and buckets into one call of each
    distance; its values are those of a call per pair to float32 rounding (the compiler may
    fuse the two differently: 1 of the 48 values here differed in its last bit), and
    ``box_clearances`` equals each box collider's own function."""
    rng = np.random.default_rng(5)
    a = env.arm
    q = jnp.asarray(rng.uniform(a.joint_lower, a.joint_upper, size=(48, 3)), jnp.float32)
    scenarios = ex.sample_scenarios(48, seed=2)

    @jax.jit
    def both(q, scenarios):
        points = ex.arm_points(q, a)
        poses = env.poses(scenarios, 0.0)
        checks = collision._truck_checks(points, poses, a, env.objects)
        checks += collision._body_checks(points, poses, a, env.objects)
        stacked = boxes.box_checks_clearance(checks, a)
        one_by_one = [_one_check_pair_by_pair(check, a) for check in checks]
        grouped = collision.box_clearances(
            points, poses, a, env.objects, ("rover", "truck", "body")
        )
        own = {
            "rover": collision.rover_clearance(points, poses, a, env.objects),
            "truck": collision.truck_clearance(points, poses, a, env.objects),
            "body": collision.body_clearance(points, a, env.objects),
        }
        return stacked, one_by_one, grouped, own

    stacked, one_by_one, grouped, own = both(q, scenarios)
    assert len(stacked) == 4
    for mine, theirs in zip(stacked, one_by_one):
        np.testing.assert_allclose(np.asarray(mine), np.asarray(theirs), rtol=1e-6, atol=1e-6)
    for name in own:
        np.testing.assert_allclose(np.asarray(grouped[name]), np.asarray(own[name]), rtol=1e-6)
    assert (np.asarray(grouped["body"]) < 0).any() and (np.asarray(grouped["truck"]) > 0).any()
