"""The hydraulic machine's dynamics (``sim.hydraulics``) against MuJoCo's C engine.

The reference is a numpy reimplementation of the drive law on the whole scene's MuJoCo model,
compiled by MuJoCo from the MJCF (``env.mj_model``; contacts and constraints are off there too),
in float64: each physics step, the valve's exact first-order filter; ``mujoco.mj_forward`` at the
step's state, ``mujoco.mj_fullM`` and ``qfrc_bias`` (the arm's equations of motion); the mixed
solve (:func:`mixed_solve`: the joints of given acceleration reach their valves' speeds, those
whose torque would pass the pressure limit exert it, a joint at its end stop commanded into it
rests there and the stop exerts its torque); the drives' torques as ``ctrl``, the stops' as
``qfrc_applied``, ``mujoco.mj_step``; then the joint angles clipped to their ranges and a
joint's speed into its stop zeroed. Its parameters are read from the MJCF (the numeric
``flow_limit``, the actuators' ``dynprm[0]`` and force ranges, the joint ranges, the payload
body's inertia per kilogram). The library's side is ``Env.physics_substep`` in float32, one
compiled program of :data:`DECISIONS` decisions from a pose, a payload and an action sequence.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from excavator_jax.core.errors import InputError
from excavator_jax.core.names import ACTIONS
from excavator_jax.sim import arm_dynamics, hydraulics
from excavator_jax.sim.config import EnvConfig
from excavator_jax.sim.env import ACTION_DIRECTIONS, ArmState, make_env
from excavator_jax.sim.scenarios import sample_scenarios
from excavator_jax.sim.scene import mjx

#: Decisions of every run (one compiled program serves them all).
DECISIONS = 60
#: Radians: MJX (float32) and C (float64) joint angles agree within this over a whole episode
#: (the largest difference seen: 4.9e-7 rad here; 9.6e-7 rad over 20 random 60-decision episodes
#: and 1.8e-6 rad over 20 of 150 decisions in experiments/hydraulic_checks.py).
EPISODE_TOL = 1e-5
#: A fixed episode: accelerate the swing, brake it, move boom and stick, swing back.
EPISODE = (("swing_left", 15), ("no_op", 12), ("boom_up", 6), ("stick_out", 6))
EPISODE += (("swing_right", 8), ("boom_down", 5), ("stick_in", 5), ("no_op", 3))
LIGHT, HEAVY = hydraulics.PAYLOAD_RANGE_KG


def held(*pairs) -> np.ndarray:
    """``(DECISIONS,)`` int32 actions from ``(name, decisions)`` pairs, padded with no-ops."""
    names = [a for a, k in pairs for _ in range(k)]
    names += ["no_op"] * (DECISIONS - len(names))
    return np.array([ACTIONS.index(a) for a in names], np.int32)


def mjx_rollout_fn(env):
    """``f(payload_kg, start_qpos, actions) -> (qpos, qvel, ctrl)``, each ``(substeps, 3)``."""

    @jax.jit
    def rollout(payload_kg, start, actions):
        model = hydraulics.with_payload(env.scene.physics_mjx_model, env.hydraulics, payload_kg)
        zeros = jnp.zeros(3, jnp.float32)
        arm = ArmState(qpos=start, qvel=zeros, ctrl=zeros, act=zeros)

        def sub(a, command):
            a = env.physics_substep(model, a, command)
            return a, (a.qpos, a.qvel, a.ctrl)

        commands = jnp.repeat(env.velocities[actions], env.substeps, axis=0)
        return jax.lax.scan(sub, arm, commands)[1]

    return lambda kg, start, actions: tuple(
        np.asarray(x) for x in rollout(jnp.float32(kg), jnp.asarray(start, jnp.float32), actions)
    )


def payload_model(mj_model: mujoco.MjModel, payload_kg: float) -> mujoco.MjModel:
    """A copy of ``mj_model`` whose payload body weighs ``payload_kg``, its inertia scaled."""
    model = copy.deepcopy(mj_model)
    b = model.body("payload").id
    model.body_inertia[b] *= payload_kg / model.body_mass[b]
    model.body_mass[b] = payload_kg
    return model


def mixed_solve(full, bias, target, locked, limit):
    """The drive law's torques in numpy float64, by blocks: ``(torque, qacc)``, ``(3,)`` each.

    Joints ``F`` of given acceleration (``target``) and ``S`` of given torque (their limits):
    ``qacc_S = M_SS^-1 (tau_S - bias_S - M_SF target_F)``, then ``tau = M qacc + bias``. Starting
    with ``S`` empty, each of three rounds moves every joint not ``locked`` whose torque passes
    its ``limit`` into ``S`` at that limit, signed as its torque."""
    given, given_torque = np.zeros(len(bias), bool), np.zeros(len(bias))
    for round_ in range(len(bias) + 1):
        f, s = ~given, given
        qacc = np.where(f, target, 0.0)
        rhs = given_torque[s] - bias[s] - full[np.ix_(s, f)] @ target[f]
        qacc[s] = np.linalg.solve(full[np.ix_(s, s)], rhs) if s.any() else rhs
        torque = np.where(given, given_torque, full @ qacc + bias)
        over = ~given & ~locked & (np.abs(torque) > limit)
        if round_ == len(bias) or not over.any():
            return torque, qacc
        given_torque[over] = np.sign(torque[over]) * limit[over]
        given |= over


def drive_law(full, bias, qpos, qvel, speed, lo, hi, dt, limit):
    """``(torque, reaction, locked)``: the drives' torques and the stops' reactions. A joint at a
    stop commanded into it is locked (brought to rest, its load on the stop) unless the stop
    would have to pull it, in which case its drive takes it again."""
    at_lo, at_hi = qpos <= lo, qpos >= hi
    locked = (at_lo & (speed <= 0)) | (at_hi & (speed >= 0))
    for release in (True, False):
        target = np.where(locked, -qvel, speed - qvel) / dt
        torque, _ = mixed_solve(full, bias, target, locked, limit)
        if release:
            locked = locked & ~((at_lo & (torque < 0)) | (at_hi & (torque > 0)))
    return np.where(locked, 0.0, torque), np.where(locked, torque, 0.0), locked


def c_rollout(mj_model, payload_kg, start, actions, substeps) -> dict[str, np.ndarray]:
    """The drive law in numpy and MuJoCo C: ``qpos``, ``qvel``, ``ctrl`` (the drives' torques),
    ``reaction`` (the stops', ``qfrc_applied``), ``force`` (C's ``actuator_force``) and
    ``saturated`` (the drives at their pressure limit) after each physics step, ``(steps, 3)``."""
    m = payload_model(mj_model, payload_kg)
    d = mujoco.MjData(m)
    assert np.array_equal(m.jnt_dofadr[m.actuator_trnid[:, 0]], np.arange(m.nu))  # actuator = dof
    dt, tau = m.opt.timestep, m.actuator_dynprm[:, 0].copy()
    flow, limit = m.numeric("flow_limit").data, m.actuator_forcerange[:, 1]
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    d.qpos[:] = np.asarray(start, np.float32)
    full, valve = np.zeros((m.nv, m.nv)), np.zeros(m.nu)
    out = {k: [] for k in ("qpos", "qvel", "ctrl", "reaction", "force", "saturated")}
    for action in np.repeat(actions, substeps):
        command = ACTION_DIRECTIONS[action] * flow
        valve = command + (valve - command) * np.exp(-dt / tau)
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        bias = d.qfrc_bias.copy()
        torque, reaction, locked = drive_law(full, bias, d.qpos, d.qvel, valve, lo, hi, dt, limit)
        d.ctrl[:] = torque
        d.qfrc_applied[:] = reaction
        mujoco.mj_step(m, d)
        d.qpos[:] = np.clip(d.qpos, lo, hi)
        d.qvel[((d.qpos <= lo) & (d.qvel < 0)) | ((d.qpos >= hi) & (d.qvel > 0))] = 0.0
        saturated = ~locked & (np.abs(d.ctrl) == limit)
        values = (d.qpos, d.qvel, d.ctrl, d.qfrc_applied, d.actuator_force, saturated)
        for k, v in zip(out, values, strict=True):
            out[k].append(v.copy())
    return {k: np.array(v) for k, v in out.items()}


def c_dynamics(mj_model, payload_kg, qpos):
    """C's ``(qM, qfrc_bias)`` at rest at ``qpos``: the mass matrix and the gravity torques."""
    m = payload_model(mj_model, payload_kg)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return full, d.qfrc_bias.copy()


def braking_decelerations(env, run, joint) -> np.ndarray:
    """rad/s², ``joint``'s deceleration over each step whose torque was at the pressure limit
    against its motion (braking), from the step's speeds."""
    v, ctrl = run["qvel"][:, joint], run["ctrl"][:, joint]
    before, after, torque = v[:-1], v[1:], ctrl[1:]
    dt, limit = env.mj_model.opt.timestep, env.mj_model.actuator_forcerange[joint, 1]
    braking = (np.abs(torque) >= limit) & (torque * before < 0)
    return ((before - after) * np.sign(before) / dt)[braking]


@pytest.fixture(scope="module")
def henv():
    return make_env(EnvConfig(dynamics="hydraulic"))


@pytest.fixture(scope="module")
def both(henv):
    """``f(payload_kg, start_qpos, actions) -> (mjx, c)``: the two runs as dicts of arrays."""
    mjx_run = mjx_rollout_fn(henv)

    def run(kg, start, actions):
        qpos, qvel, ctrl = mjx_run(kg, start, actions)
        c = c_rollout(henv.mj_model, kg, start, actions, henv.substeps)
        return dict(qpos=qpos, qvel=qvel, ctrl=ctrl), c

    return run


@pytest.fixture(scope="module")
def episodes(both):
    return [both(float(s.payload_kg), s.start_qpos, held(*EPISODE)) for s in sample_scenarios(4, 0)]


def test_mjx_follows_mujoco_c_over_whole_episodes(henv, episodes):
    """Four scenarios' episodes of the fixed held-action sequence: MJX's joint angles equal C's
    within EPISODE_TOL at every step, and its torques within 1e-4 of each pressure limit."""
    for mjx_run, c in episodes:
        assert np.abs(mjx_run["qpos"] - c["qpos"]).max() < EPISODE_TOL
        limit = np.asarray(henv.hydraulics.torque_limit)
        assert np.all(np.abs(mjx_run["ctrl"] - c["ctrl"]).max(axis=0) < 1e-4 * limit)
        assert np.ptp(c["qpos"], axis=0).min() > 0.15  # every joint moved


def test_torques_stay_within_the_force_range(henv, episodes):
    """The torques MJX applies and C's actuator forces never exceed the force range, and the
    swing's reach it (its drive is torque-limited for most of the episode)."""
    limit = np.asarray(henv.hydraulics.torque_limit)
    np.testing.assert_array_equal(henv.mj_model.actuator_forcerange[:, 1], limit)
    for mjx_run, c in episodes:
        assert np.all(np.abs(mjx_run["ctrl"]) <= limit) and np.all(np.abs(c["force"]) <= limit)
        np.testing.assert_array_equal(c["force"], c["ctrl"])
        assert np.mean(np.abs(mjx_run["ctrl"][:, 0]) == limit[0]) > 0.5


@pytest.mark.parametrize("kg", [LIGHT, HEAVY])
def test_no_op_holds_the_load_with_the_gravity_torque(henv, both, kg):
    """Boom up and stick in, then no-op: the arm settles (speeds below 1e-6 rad/s), and the
    holding torques of boom and stick equal C's qfrc_bias at the pose within 1e-4 relative (the
    swing's within 1 N m of zero)."""
    mjx_run, _ = both(kg, (0.2, 0.3, -1.0), held(("boom_up", 5), ("stick_in", 5)))
    assert np.abs(mjx_run["qvel"][-1]).max() < 1e-6
    _, bias = c_dynamics(henv.mj_model, kg, mjx_run["qpos"][-1])
    np.testing.assert_allclose(mjx_run["ctrl"][-1, 1:], bias[1:], rtol=1e-4)
    assert abs(mjx_run["ctrl"][-1, 0]) < 1.0 and bias[1] > 3e4


def test_heavier_payload_slows_the_force_limited_boom(henv, both):
    """Boom up from rest with the stick stretched: the heavy payload saturates the boom's drive
    in the first step (the light one does not), and the boom's speed after it is lower by at
    least 10 % (16 % here: 0.0994 against 0.1180 rad/s), equal to C's qacc dt for the step's
    torques within 1e-4 rad/s, while swing and stick, given their acceleration, stay at rest."""
    start, actions, dt = (0.0, 0.5, -0.8), held(("boom_up", 10)), henv.mj_model.opt.timestep
    light, _ = both(LIGHT, start, actions)
    heavy, _ = both(HEAVY, start, actions)
    limit = henv.hydraulics.torque_limit[1]
    assert heavy["ctrl"][0, 1] == limit and abs(light["ctrl"][0, 1]) < 0.95 * limit
    assert heavy["qvel"][0, 1] < 0.9 * light["qvel"][0, 1]
    full, bias = c_dynamics(henv.mj_model, HEAVY, start)
    expected = np.linalg.solve(full, heavy["ctrl"][0].astype(np.float64) - bias) * dt
    np.testing.assert_allclose(heavy["qvel"][0], expected, atol=1e-4)
    assert np.abs(heavy["qvel"][0, [0, 2]]).max() < 1e-6


@pytest.fixture(scope="module")
def swing_runs(both):
    """Swing left from rest to full speed at (-2.8, 0.5, -1.0), then no-op; light and heavy."""
    actions = held(("swing_left", 30))
    return {kg: both(kg, (-2.8, 0.5, -1.0), actions) for kg in (LIGHT, HEAVY)}


def test_heavier_payload_slows_the_swing_and_lengthens_its_stop(henv, swing_runs):
    """The swing's acceleration from rest (torque-limited) is the limit over C's qM[0, 0]
    within 1e-4, so light over heavy is the inertias' ratio; after full speed (0.6 rad/s) the
    stopping distance's ratio heavy over light is the inertias' within 3 %, and each stopping
    distance is within ``stopping_offsets``' bound."""
    dt, k = henv.mj_model.opt.timestep, 30 * henv.substeps - 1  # k: the last swing_left step
    inertia, stop = {}, {}
    for kg, (mjx_run, c) in swing_runs.items():
        inertia[kg] = c_dynamics(henv.mj_model, kg, (-2.8, 0.5, -1.0))[0][0, 0]
        accel = mjx_run["qvel"][0, 0] / dt
        np.testing.assert_allclose(accel, henv.hydraulics.torque_limit[0] / inertia[kg], 1e-4)
        assert abs(c["qvel"][k, 0] - 0.6) < 1e-6 and abs(c["qvel"][-1, 0]) < 1e-6
        stop[kg] = c["qpos"][-1, 0] - c["qpos"][k, 0]
        bound = hydraulics.stopping_offsets(
            jnp.asarray(mjx_run["qvel"][k]),
            jnp.full(3, 0.6),
            henv.braking,
            jnp.asarray(henv.hydraulics.valve_tau),
        )
        assert 0 < stop[kg] <= float(bound[0])
    ratio = inertia[HEAVY] / inertia[LIGHT]
    assert ratio > 1.3 and abs(stop[HEAVY] / stop[LIGHT] / ratio - 1) < 0.03


def test_braking_bounds_bound_the_swing_deceleration(henv, swing_runs, episodes):
    """In the C runs, every step of the swing braking at its pressure limit decelerates it at no
    less than ``braking_bounds``' swing bound."""
    runs = [c for _, c in episodes] + [c for _, c in swing_runs.values()]
    decel = np.concatenate([braking_decelerations(henv, c, 0) for c in runs])
    assert decel.size > 50 and decel.min() >= henv.braking[0]


@pytest.mark.parametrize(
    "joint, start, first",
    [(0, (-2.8, 0.185, -0.45), "swing_left"), (1, (0.0, 0.9, -0.6), "boom_down")],
)
def test_braking_bounds_at_the_worst_poses(henv, both, joint, start, first):
    """The heaviest payload, braking at the pressure limit, at the poses of the largest swing
    inertia (boom 0.185, stick at its outer stop -0.45) and of the boom's hardest stop (from full
    speed down, reaching (0.0, -0.60)): every saturated braking step decelerates at no less than
    ``braking_bounds`` (swing 0.2021 >= 0.1964 rad/s², boom 1.84 >= 1.70 rad/s²), and the joints
    not commanded keep their speed of zero throughout, while the braking drive is at its limit
    too (within 1e-9 rad/s in C, 1e-6 in MJX): the drive law gives them their acceleration."""
    mjx_run, c = both(HEAVY, start, held((first, 30)))
    decel = braking_decelerations(henv, c, joint)
    assert decel.size > 0 and decel.min() >= henv.braking[joint]
    others = [j for j in range(3) if j != joint]
    assert c["saturated"][:, joint].sum() >= 3 and not c["saturated"][:, others].any()
    assert np.abs(c["qvel"][:, others]).max() < 1e-9
    assert np.abs(mjx_run["qvel"][:, others]).max() < 1e-6
    assert np.abs(mjx_run["qpos"] - c["qpos"]).max() < EPISODE_TOL


def test_boom_at_full_pressure_rises_with_the_stick_at_its_stop(henv, both):
    """Boom up with the stick at its outer stop and the heaviest payload: the drive's 550 kN m
    exceed the boom's 59 kN m gravity torque, so the boom rises, at its limit for the first
    steps, never faster than its flow limit (0.3 rad/s), by 0.27 rad in the first second; the
    stick, uncommanded, stays at its stop: where the boom's reaction draws it into the stop, which
    can only push, its drive holds it (164 kN m at first, within its 270 kN m), and the stop's
    reaction never pulls; and MJX agrees with C."""
    mjx_run, c = both(HEAVY, (0.0, 0.25, -0.45), held(("boom_up", 10)))
    assert np.abs(mjx_run["qpos"] - c["qpos"]).max() < EPISODE_TOL
    boom, flow = c["qpos"][:20, 1], henv.mj_model.numeric("flow_limit").data[1]
    assert np.all(np.diff(boom) > 0) and boom[-1] - 0.25 > 0.25
    assert np.all(c["qvel"][:, 1] <= flow) and c["saturated"][:2, 1].all()
    assert np.all(c["qpos"][:, 2] == -0.45) and np.all(mjx_run["qpos"][:, 2] == np.float32(-0.45))
    assert np.abs(c["qvel"][:, 2]).max() < 1e-9 and np.abs(mjx_run["qvel"][:, 2]).max() < 1e-6
    assert c["reaction"][0, 2] == 0 and 1e5 < c["ctrl"][0, 2] < 270_000
    assert np.all(c["reaction"][:, 2] <= 0)  # at the upper stop a push is negative


def test_drive_torque_matches_the_numpy_mixed_solve(henv):
    """``hydraulics.drive_torque`` (float32) at 64 random states of the heaviest payload (angles
    in range, a third of the joints at a stop; speeds and valves' speeds up to 1.5 times the flow
    limits): its torques and the stops' reactions equal :func:`mixed_solve`'s on C's mass
    matrix and bias forces within 1e-4 of each pressure limit (9e-7 and 6e-6 seen), over 29
    locked joints, 116 saturated and 47 free."""
    m = payload_model(henv.mj_model, HEAVY)
    d, full = mujoco.MjData(m), np.zeros((m.nv, m.nv))
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    limit, flow = m.actuator_forcerange[:, 1], m.numeric("flow_limit").data
    rng = np.random.default_rng(0)
    qpos = rng.uniform(lo, hi, (64, 3))
    at_stop = rng.random((64, 3)) < 1 / 3
    qpos = np.where(at_stop, np.where(rng.random((64, 3)) < 0.5, lo, hi), qpos)
    qpos = qpos.astype(np.float32)
    qvel, speed = (rng.uniform(-1.5, 1.5, (2, 64, 3)) * flow).astype(np.float32)
    model = hydraulics.with_payload(henv.scene.physics_mjx_model, henv.hydraulics, HEAVY)
    lower, upper = henv.arm.lower, henv.arm.upper

    @jax.jit
    @jax.vmap
    def library(q, v, s):
        data = mjx.make_data(model).replace(qpos=q, qvel=v)
        return hydraulics.drive_torque(model, data, s, lower, upper, henv.hydraulics.chain)

    torque, reaction = (np.asarray(x) for x in library(qpos, qvel, speed))
    kinds = np.zeros(3, int)  # locked, saturated, free
    for i in range(64):
        # C's angles: a stop's float32 value moved onto C's float64 stop, as C's clip does.
        d.qpos[:] = np.where(at_stop[i], np.where(qpos[i] <= np.float32(lo), lo, hi), qpos[i])
        d.qvel[:] = qvel[i]
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, full)
        s = speed[i].astype(np.float64)
        dt, bias = m.opt.timestep, d.qfrc_bias.copy()
        ref, ref_reaction, locked = drive_law(full, bias, d.qpos, d.qvel, s, lo, hi, dt, limit)
        assert np.all(np.abs(torque[i] - ref) < 1e-4 * limit), i
        assert np.all(np.abs(reaction[i] - ref_reaction) < 1e-4 * limit), i
        saturated = ~locked & (np.abs(ref) == limit)
        kinds += (locked.sum(), saturated.sum(), (~locked & ~saturated).sum())
    assert np.all(kinds > 10)


def test_physics_step_is_mjx_step_with_the_drive_torques(henv):
    """``hydraulics.physics_step`` (the drive law, then the arm advanced from the accelerations
    it gives) equals ``mjx.step`` itself with the same torques as ``ctrl`` and the stops' as
    ``qfrc_applied``, at 64 random states of the heaviest payload (a third of the joints at a
    stop, speeds up to 1.5 times the flow limits): angles within 1e-6 rad, speeds within 1e-5
    rad/s (float32)."""
    m = henv.mj_model
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    flow = m.numeric("flow_limit").data
    rng = np.random.default_rng(1)
    qpos = rng.uniform(lo, hi, (64, 3))
    at_stop = rng.random((64, 3)) < 1 / 3
    qpos = np.where(at_stop, np.where(rng.random((64, 3)) < 0.5, lo, hi), qpos)
    qvel, valve, command = (rng.uniform(-1.5, 1.5, (3, 64, 3)) * flow).astype(np.float32)
    model = hydraulics.with_payload(henv.scene.physics_mjx_model, henv.hydraulics, HEAVY)
    lower, upper = henv.arm.lower, henv.arm.upper

    @jax.jit
    @jax.vmap
    def both(q, v, a, c):
        data = mjx.make_data(model).replace(qpos=q, qvel=v)
        chain = henv.hydraulics.chain
        ours, speed = hydraulics.physics_step(model, data, a, c, lower, upper, chain)
        torque, reaction = hydraulics.drive_torque(model, data, speed, lower, upper, chain)
        theirs = mjx.step(model, data.replace(ctrl=torque, qfrc_applied=reaction))
        return ours.qpos, ours.qvel, ours.ctrl, theirs.qpos, theirs.qvel, torque

    q, v, ctrl, q_ref, v_ref, torque = (
        np.asarray(x) for x in both(qpos.astype(np.float32), qvel, valve, command)
    )
    assert np.abs(q - q_ref).max() < 1e-6
    assert np.abs(v - v_ref).max() < 1e-5
    # The recorded ctrl is the drive law's torque, to float32 rounding (XLA fuses the two
    # computations of it into different loops).
    assert np.abs(ctrl - torque).max() <= 1e-6 * np.abs(torque).max()
    assert np.abs(v - qvel).max() > 0.01  # the states move: the comparison is not of rest


@pytest.mark.parametrize("kg", [LIGHT, HEAVY])
def test_closed_form_mass_matrix_and_bias_are_mujocos(henv, kg):
    """``arm_dynamics.mass_and_bias`` (float64, the MJX model with payload ``kg``) equals C's
    ``mj_fullM`` and ``qfrc_bias`` on the compiled MJCF at 32 random angles and rates (rates up
    to twice the flow limits, so that the velocity-product forces count), to 1e-7 relative (the
    MJX model's fields are float32 copies of C's: 7e-10 seen)."""
    m = payload_model(henv.mj_model, kg)
    d, full = mujoco.MjData(m), np.zeros((m.nv, m.nv))
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    flow = m.numeric("flow_limit").data
    rng = np.random.default_rng(int(kg))
    chain = henv.hydraulics.chain
    with jax.enable_x64(True):
        model = hydraulics.with_payload(henv.scene.physics_mjx_model, henv.hydraulics, kg)
        model = jax.tree.map(_widened, model)
        ours = jax.jit(lambda q, v: arm_dynamics.mass_and_bias(model, chain, q, v))
        velocity_terms = 0.0
        for _ in range(32):
            d.qpos[:] = rng.uniform(lo, hi)
            d.qvel[:] = rng.uniform(-2, 2, 3) * flow
            mujoco.mj_forward(m, d)
            mujoco.mj_fullM(m, d, full)
            mass, bias = (np.asarray(x) for x in ours(d.qpos.copy(), d.qvel.copy()))
            np.testing.assert_allclose(mass, full, rtol=1e-7, atol=1e-7 * np.abs(full).max())
            scale = np.abs(d.qfrc_bias).max()
            np.testing.assert_allclose(bias, d.qfrc_bias, rtol=1e-7, atol=1e-7 * scale)
            d.qvel[:] = 0.0
            mujoco.mj_forward(m, d)
            velocity_terms = max(velocity_terms, np.abs(bias - d.qfrc_bias).max() / scale)
    assert velocity_terms > 1e-3  # the rates' forces are part of what was compared


def _floating(x) -> bool:
    return isinstance(x, (np.ndarray, jax.Array)) and jnp.issubdtype(x.dtype, jnp.floating)


def _widened(x):
    """A floating leaf of an MJX model in float64, widened on the host (a conversion on the
    device would compile a program per leaf's shape); other leaves as they are."""
    return jax.device_put(np.asarray(x, np.float64)) if _floating(x) else x


def test_arm_dynamics_refuses_a_joint_that_is_not_a_hinge():
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='slide'/><geom size='0.1'/></body>"
        "</worldbody></mujoco>"
    )
    with pytest.raises(InputError, match="hinge"):
        arm_dynamics.chain_of(model)


def test_zero_moment_point_is_mujocos(henv):
    """``arm_dynamics.zero_moment_point`` (float64) equals the point where C's reaction of the
    world on the machine (``cfrc_int`` of its root after ``mj_rnePostConstraint``, with the
    joints' accelerations set) has no horizontal moment, at 16 random angles, rates and
    accelerations, to 1e-9 m."""
    m = henv.mj_model
    d = mujoco.MjData(m)
    root = m.body("undercarriage").id
    rng = np.random.default_rng(2)
    chain = henv.hydraulics.chain
    with jax.enable_x64(True):
        model = jax.tree.map(_widened, henv.scene.physics_mjx_model)
        ours = jax.jit(lambda q, v, a: arm_dynamics.zero_moment_point(model, chain, q, v, a))
        for _ in range(16):
            q = rng.uniform(m.jnt_range[:3, 0], m.jnt_range[:3, 1])
            v, a = rng.normal(size=3) * 0.5, rng.normal(size=3)
            d.qpos[m.jnt_qposadr[:3]], d.qvel[:3] = q, v
            mujoco.mj_forward(m, d)
            d.qacc[:3] = a
            mujoco.mj_rnePostConstraint(m, d)
            torque, force = d.cfrc_int[root][:3], d.cfrc_int[root][3:]
            moment = torque + np.cross(d.subtree_com[root], force)  # about the world origin
            expected = np.array([-moment[1], moment[0]]) / force[2]
            np.testing.assert_allclose(np.asarray(ours(q, v, a)), expected, atol=1e-9)


def test_tipping_margin_is_the_zero_moment_points_distance_inside_the_tracks(henv):
    """``motion.tipping_margin``: where the ground pushes up (``F_z > 0``), the zero-moment
    point's distance inside the tracks' footprint times ``F_z`` over the machine's weight; where
    the arm's acceleration unloads the tracks entirely (``F_z <= 0``), negative."""
    from excavator_jax.sim import motion
    from excavator_jax.sim.env import ArmState

    model = hydraulics.with_payload(henv.scene.physics_mjx_model, henv.hydraulics, HEAVY)
    chain = henv.hydraulics.chain
    weight = float(np.sum(model.body_mass)) * 1.62
    rng = np.random.default_rng(4)
    lo, hi = henv.mj_model.jnt_range[:3, 0], henv.mj_model.jnt_range[:3, 1]
    seen = set()
    for scale in (0.2, 0.2, 0.2, 30.0, 30.0, 30.0):
        q = jnp.asarray(rng.uniform(lo, hi), jnp.float32)
        v = jnp.asarray(rng.normal(size=3) * 0.3, jnp.float32)
        a = jnp.asarray(rng.normal(size=3) * scale, jnp.float32)
        arm = ArmState(qpos=q, qvel=v, ctrl=jnp.zeros(3), act=jnp.zeros(3))
        margin = float(motion.tipping_margin(henv, model, arm, a))
        force, _ = arm_dynamics.ground_reaction(model, chain, q, v, a)
        if force[2] > 0:
            zmp = np.asarray(arm_dynamics.zero_moment_point(model, chain, q, v, a))
            inside = np.min(henv.support - np.abs(zmp))
            assert margin == pytest.approx(inside * float(force[2]) / weight, rel=1e-4, abs=1e-4)
        else:
            assert margin < 0
        seen.add(bool(force[2] > 0))
    assert seen == {True, False}  # both cases met
