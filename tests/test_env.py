import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import excavator_jax as ex
from excavator_jax.sim import collision
from excavator_jax.sim.env import ACTION_DIRECTIONS, NOOP


def test_api_shape(env, scenarios, reset_fn):
    assert env.num_actions == 7 and len(ex.ACTIONS) == 7
    assert env.mj_model.nu == 3
    states = reset_fn(scenarios)
    chex.assert_shape(states.obs, (len(scenarios), ex.OBS_SIZE))
    chex.assert_shape(states.allowed, (len(scenarios), 7))
    chex.assert_type(states.t, jnp.int32)
    assert not np.any(states.done)
    assert np.all(states.allowed[:, NOOP])


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_random_masked_episodes_respect_invariants(
    env, scenarios, reset_fn, random_rollout_fn, seed
):
    states = reset_fn(scenarios)
    final, (qpos, t, done, success, collided, actions) = random_rollout_fn(
        states, jax.random.key(seed)
    )
    lo, hi = np.asarray(env.arm.lower), np.asarray(env.arm.upper)
    assert np.all(qpos >= lo - 1e-6) and np.all(qpos <= hi + 1e-6)
    assert np.all(t <= env.config.max_decisions)
    assert np.all(final.done)  # every episode is over by 150 decisions
    assert not np.any(success & collided)
    # Exactly one outcome per finished episode.
    outcomes = final.success.astype(int) + final.collided.astype(int) + final.timed_out.astype(int)
    assert np.all(outcomes == 1)
    # Frozen after done: from the decision an episode ended, its t and joint angles never change.
    t, qpos, done = np.asarray(t), np.asarray(qpos), np.asarray(done)
    ended = np.argmax(done, axis=0)  # first decision after which each episode is done
    for e in range(t.shape[1]):
        assert np.all(t[ended[e] :, e] == t[ended[e], e])
        assert np.all(qpos[ended[e] :, e] == qpos[ended[e], e][None])
    assert np.all(t[ended, np.arange(t.shape[1])] == final.t)


def test_a_finished_episode_stays_frozen_whatever_the_action(env, scenarios, reset_fn, step_fn):
    """Step finished episodes with every action: every field of the state stays as it was."""
    # Make every episode finish at once: the rock on the bucket.
    buckets = np.asarray(ex.arm_points(jnp.asarray(scenarios.start_qpos), env.arm)[:, 3])
    radius = np.maximum(1.0, buckets[:, 2] / env.objects.rock_embed).astype(np.float32)
    states = reset_fn(scenarios.replace(rock_xy=buckets[:, :2], rock_radius=radius))
    # Actions as int32 arrays, as the other batched steps give them: the same compiled step.
    done = step_fn(states, np.full(len(scenarios), NOOP, np.int32))
    assert np.all(done.done) and np.all(done.collided)
    for action in range(ex.NUM_ACTIONS):
        again = step_fn(done, np.full(len(scenarios), action, np.int32))
        for before, after in zip(jax.tree.leaves(done), jax.tree.leaves(again), strict=True):
            np.testing.assert_array_equal(np.asarray(before), np.asarray(after))


def _scenario(scenarios, **changes):
    one = scenarios[0]
    return one.replace(**{k: np.asarray(v, np.float32) for k, v in changes.items()})


def _bucket(env, scenario):
    return np.asarray(ex.arm_points(jnp.asarray(scenario.start_qpos), env.arm)[3])


@pytest.fixture(scope="module")
def step1(env):
    return jax.jit(env.step)


@pytest.fixture(scope="module")
def reset1(env):
    return jax.jit(env.reset)


def test_bucket_inside_rock_collides(env, scenarios, reset1, step1):
    s = scenarios[0]
    b = _bucket(env, s)
    s = _scenario(scenarios, rock_xy=b[:2], rock_radius=max(1.0, b[2] / env.objects.rock_embed))
    out = step1(reset1(s), NOOP)
    assert bool(out.collided) and bool(out.collided_with[0]) and not bool(out.success)
    assert bool(out.done)


def test_bucket_inside_rover_collides(env, scenarios, reset1, step1):
    s = scenarios[0]
    b = _bucket(env, s)
    s = _scenario(scenarios, rover_xy=b[:2], rover_speed=0.0)
    out = step1(reset1(s), NOOP)
    assert bool(out.collided) and bool(out.collided_with[1])
    assert not bool(out.success)


def test_bucket_inside_dump_area_succeeds(env, scenarios, reset1, step1):
    s = scenarios[0]
    # Raise the arm to the dump area's height, then put the dump area's centre on the bucket.
    boom = np.linspace(0.0, 0.9, 91)
    q = np.stack([np.zeros_like(boom), boom, np.full_like(boom, -1.2)], -1).astype(np.float32)
    z = np.asarray(ex.arm_points(jnp.asarray(q), env.arm)[:, 3, 2])
    s = s.replace(start_qpos=q[np.argmin(np.abs(z - env.objects.dump_centre[2]))])
    b = _bucket(env, s)
    yaw = 0.3
    offset = np.asarray(collision.rotate_z(jnp.asarray(env.objects.dump_centre), yaw))
    s = s.replace(
        truck_xy=(b[:2] - offset[:2]).astype(np.float32),
        truck_yaw=np.float32(yaw),
        rock_xy=np.asarray([-8.0, -8.0], np.float32),
        rover_xy=np.asarray([-30.0, 30.0], np.float32),
        rover_speed=np.float32(0.0),
    )
    # The dump's centre is at its height above ground: put the bucket there.
    dz = env.objects.dump_centre[2] - b[2]
    assert abs(dz) < env.objects.dump_half[2], "test layout: bucket height must be in the dump band"
    out = step1(reset1(s), NOOP)
    assert bool(out.success) and not bool(out.collided) and bool(out.done)


def test_far_from_everything_is_neither(env, scenarios, reset1, step1):
    s = _scenario(
        scenarios,
        rock_xy=[-9.0, -9.0],
        rover_xy=[-30.0, 30.0],
        rover_speed=0.0,
        truck_xy=[-9.0, 9.0],
    )
    out = step1(reset1(s), NOOP)
    assert not bool(out.collided) and not bool(out.success) and not bool(out.done)
    assert int(out.t) == 1


def test_mask_excludes_joint_limits_and_keeps_noop(env, scenarios, reset1):
    upper = np.asarray(env.arm.upper)
    s = scenarios[0].replace(start_qpos=np.asarray([0.0, upper[1] - 0.001, -1.0], np.float32))
    s = s.replace(rock_xy=np.asarray([-9.0, -9.0], np.float32))
    mask = np.asarray(env.action_mask(reset1(s)))
    assert not mask[ex.ACTIONS.index("boom_up")]
    assert mask[NOOP] and mask[ex.ACTIONS.index("boom_down")]


def test_mask_excludes_an_imminent_collision(env, scenarios, reset1):
    boom_down = ex.ACTIONS.index("boom_down")
    base = scenarios[0].replace(
        start_qpos=np.asarray([0.0, 0.7, -1.2], np.float32),
        rover_xy=np.asarray([-30.0, 30.0], np.float32),
        rover_speed=np.float32(0.0),
    )
    q_next = base.start_qpos + ACTION_DIRECTIONS[boom_down] * np.asarray(env.arm.speed) * 0.1
    b_next = np.asarray(ex.arm_points(jnp.asarray(q_next), env.arm)[3])
    # A rock right under where the bucket will be after lowering the boom, its top 0.1 m above
    # the bucket's lowest point there (the rock's centre sits at rock_embed * radius).
    radius = (b_next[2] - env.arm.bucket_radius + 0.1) / (1 + env.objects.rock_embed)
    far = base.replace(rock_xy=np.asarray([-9.0, -9.0], np.float32))
    near = base.replace(rock_xy=b_next[:2].astype(np.float32), rock_radius=np.float32(radius))
    assert bool(env.action_mask(reset1(far))[boom_down])
    mask = np.asarray(env.action_mask(reset1(near)))
    assert not mask[boom_down] and mask[NOOP]


def test_vmapped_batch_equals_one_by_one(env, scenarios, reset_fn, step_fn, reset1, step1):
    actions = np.array([0, 4, 5, 2, 3, 6, 1, 4])
    batch = step_fn(step_fn(reset_fn(scenarios), actions), actions)
    for i in range(len(scenarios)):
        one = step1(step1(reset1(scenarios[i]), int(actions[i])), int(actions[i]))
        np.testing.assert_allclose(batch.data.qpos[i], one.data.qpos, atol=1e-5)
        np.testing.assert_allclose(batch.obs[i], one.obs, atol=1e-4)
        np.testing.assert_array_equal(batch.allowed[i], one.allowed)
        assert bool(batch.done[i]) == bool(one.done)
        np.testing.assert_allclose(batch.path_length[i], one.path_length, rtol=1e-4, atol=1e-5)


def test_the_arm_state_is_all_a_physics_step_reads(env, scenarios):
    """``mjx.Data`` carried from step to step (its warm start, time and derived arrays
    included) and ``Env.physics_data`` of its ``qpos``, ``qvel`` and ``ctrl`` give bitwise the
    same next step, so ``State`` carries the three alone."""
    from excavator_jax.sim.env import ArmState
    from excavator_jax.sim.scene import mjx

    model = env.scene.physics_mjx_model
    step = jax.jit(jax.vmap(lambda d: mjx.step(model, d)))
    qpos = jnp.asarray(scenarios.start_qpos, jnp.float32)
    ctrl = jnp.tile(jnp.asarray(env.velocities[4] + env.velocities[0]), (len(scenarios), 1))
    data_of = jax.jit(jax.vmap(env.physics_data))  # one program (eagerly: one an operation)
    carried = data_of(ArmState(qpos, qpos * 0.0, ctrl))
    # Committed to the device, as the step's outputs are: one program for every call below.
    carried = jax.device_put(carried, jax.devices()[0])
    for _ in range(12):
        carried = step(carried)
    rebuilt = data_of(ArmState(carried.qpos, carried.qvel, carried.ctrl))
    assert not np.array_equal(carried.time, rebuilt.time)  # what the rebuilt data lacks
    a, b = step(carried), step(rebuilt)
    assert float(jnp.abs(a.qvel).max()) > 0.01  # the arm moves
    np.testing.assert_array_equal(a.qpos, b.qpos)
    np.testing.assert_array_equal(a.qvel, b.qvel)


def test_reset_and_step_compile_once_per_shape(scenarios, reset1, step1):
    """New scenarios, states and actions of the same shapes run the programs already compiled
    (the module's single-episode ``reset`` and ``step``): nothing is traced again."""
    state = step1(reset1(scenarios[0]), NOOP)  # actions as the module's other tests give them
    programs = reset1._cache_size(), step1._cache_size()
    for a in [3, 6, 4]:
        state = step1(state, a)
    step1(reset1(scenarios[1]), 5)
    assert (reset1._cache_size(), step1._cache_size()) == programs


def test_bad_actions_and_scenarios_are_rejected(env, scenarios, reset1):
    state = reset1(scenarios[0])
    for bad in (7, -1, 2.5):
        with pytest.raises(ValueError, match="action"):
            env.step(state, bad)
    with pytest.raises(ValueError, match="rock_radius"):
        env.reset(scenarios[0].replace(rock_radius=np.float32(np.nan)))


def test_the_machine_is_named_and_must_match_its_scene(env):
    """``EnvConfig.dynamics`` names one of the machines, and a scene of the other machine's MJCF
    is refused; the servo environment has no valves to carry."""
    from excavator_jax.sim.config import EnvConfig
    from excavator_jax.sim.env import make_env

    with pytest.raises(ValueError, match="dynamics: expected one of servo, hydraulic"):
        EnvConfig(dynamics="pneumatic")
    with pytest.raises(ValueError, match="the scene's MJCF is a 'servo' machine"):
        make_env(EnvConfig(dynamics="hydraulic"), scene=env.scene)
    assert env.config.dynamics == "servo" and env.scene.dynamics == "servo"
    assert env.hydraulics is None and not env.hydraulic


def test_every_program_that_steps_an_environment_shares_one_trace(monkeypatch, scenarios):
    """``reset`` and ``step`` trace their bodies once per environment and shapes: a second and a
    third program that step the same environment (another policy's pool, a longer rollout)
    reuse that trace instead of tracing MJX again."""
    from excavator_jax.sim.env import Env

    traced = {"reset": 0, "step": 0}
    reset, step = Env._reset, Env._step

    def counting(name, body):
        def wrapper(self, *args):
            traced[name] += 1
            return body(self, *args)

        return wrapper

    monkeypatch.setattr(Env, "_reset", counting("reset", reset))
    monkeypatch.setattr(Env, "_step", counting("step", step))
    env = ex.make_env()  # its traced bodies wrap the counting ones
    states = jax.jit(jax.vmap(env.reset)).trace(scenarios).out_info
    states = jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype), states)
    actions = jax.ShapeDtypeStruct((len(scenarios),), jnp.int32)
    programs = (
        lambda s, a: env.step(s, a),
        lambda s, a: env.step(env.step(s, a), (a + 1) % env.num_actions),
        lambda s, a: env.step(s, jnp.zeros_like(a)).obs,
    )
    for program in programs:
        jax.jit(jax.vmap(program)).trace(states, actions)
    jax.jit(jax.vmap(env.reset)).trace(scenarios)
    assert traced == {"reset": 1, "step": 1}


def test_a_step_reads_the_clearances_at_every_substep_and_masks_at_the_next_poses(
    env, scenarios, reset_fn, step_fn
):
    """The step computes its substeps' clearances and the next decision's mask in one call: the
    same as the clearances at each substep's pose, replayed one by one, and the mask of the
    clearances at each action's next pose. Every other episode starts with the rock on its
    bucket, so that the step collides and the mask closes actions."""
    bucket = np.asarray(ex.arm_points(jnp.asarray(scenarios.start_qpos), env.arm)[:, 3])
    rock_xy, radius = np.array(scenarios.rock_xy), np.array(scenarios.rock_radius)
    rock_xy[::2] = bucket[::2, :2]
    radius[::2] = np.maximum(1.0, bucket[::2, 2] / env.objects.rock_embed)
    states = reset_fn(scenarios.replace(rock_xy=rock_xy, rock_radius=radius))
    actions = jnp.arange(len(scenarios)) % ex.NUM_ACTIONS
    out = step_fn(states, actions)
    sub_dt = env.config.decision_dt / env.substeps

    def replay(state, action):
        model, arm = env.physics_model(state.scenario), state.data
        where, clears = (state.scenario, state.heights), []
        for k in range(env.substeps):
            arm = env.physics_substep(model, arm, env.velocities[action])
            time_k = (k + 1) * sub_dt
            clears.append(env.clearances(arm.qpos, *where, time_k, state.flatness))
        q_next, within = ex.hold_action(env, arm.qpos, jnp.arange(ex.NUM_ACTIONS), 1)
        ahead = env.clearances(q_next, *where, 2 * env.config.decision_dt, state.flatness)
        return jnp.stack(clears), ahead, within

    clears, ahead, within = jax.jit(jax.vmap(replay))(states, actions)
    clears, ahead = np.asarray(clears), np.asarray(ahead)
    np.testing.assert_array_equal(
        out.collided_with, np.asarray(states.collided_with) | (clears < 0).any(1)
    )
    first = np.minimum(np.asarray(states.min_clearance), clears[:, :, :2].min(axis=(1, 2)))
    np.testing.assert_allclose(out.min_clearance, first, atol=1e-6)
    safe = ((ahead > env.config.mask_margin) | ~np.asarray(states.checked)[:, None]).all(-1)
    mask = np.asarray(within) & safe
    mask[:, NOOP] = True
    np.testing.assert_array_equal(out.allowed, mask)
    assert np.asarray(out.collided_with)[::2, 0].all() and not mask[::2].all()  # not vacuous
