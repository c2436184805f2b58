"""The lookahead through the hydraulic machine's dynamics, and the likelihood's gradients through it.

* The dynamic rollout's poses are the environment's, action by action, when the action is held.
* Demonstration sets carry what the rollout starts from: the joint rates are the observation's,
  and the valves' speeds replay from the actions alone.
* The demonstrations' log-likelihood under the dynamic lookahead is differentiable in the
  machine's physics (the payload, the valve's time constant, the pressure limits), and
  ``jax.grad`` agrees with central finite differences in float64.
"""

from __future__ import annotations

import copy
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from excavator_jax.core.names import ACTIONS, NUM_ACTIONS
from excavator_jax.irl import features, scene_likelihood
from excavator_jax.irl.modules import Module
from excavator_jax.sim.config import EnvConfig
from excavator_jax.sim.env import make_env
from excavator_jax.sim.scenarios import sample_scenarios

#: Actions held for several decisions each: the swing accelerates and brakes, boom and stick move.
SCRIPT = ["swing_left"] * 6 + ["boom_up"] * 2 + ["no_op"] * 2 + ["stick_out"] * 2
DYNAMIC = features.LookaheadConfig(horizon=4, rollout="dynamic")
#: The gradient check's lookahead: one decision (its gradient's program compiles in about half a
#: minute, whatever the horizon: the rollout is one scan).
GRADIENT = features.LookaheadConfig(horizon=1, rollout="dynamic")
THETA = {"r": [1.0, 2.0], "gamma": [0.8, 0.9], "eta": 0.5}
MODULES = (
    Module("obstacle_avoidance", ("rock", "rover"), -1.0, "spatial"),
    Module("targeted_placement", ("dump",), 1.0, "spatial"),
)


@pytest.fixture(scope="module")
def hydraulic():
    return make_env(EnvConfig(dynamics="hydraulic"))


@pytest.fixture(scope="module")
def episodes(hydraulic):
    """Two hydraulic episodes of ``SCRIPT``, as a demonstration set, and every state's arm."""
    scenarios = sample_scenarios(2, 3)
    step = jax.jit(jax.vmap(hydraulic.step))
    state = jax.vmap(hydraulic.reset)(scenarios)
    qpos, obs, masks, arms = [], [], [], []
    tipping = [np.asarray(state.tipping_margin)]
    actions = np.array([ACTIONS.index(a) for a in SCRIPT], np.int32)
    for a in actions:
        qpos.append(np.asarray(state.data.qpos))
        obs.append(np.asarray(state.obs))
        masks.append(np.asarray(state.allowed))
        arms.append(jax.tree.map(np.asarray, state.data))
        state = step(state, jnp.full((2,), a, jnp.int32))
        tipping.append(np.asarray(state.tipping_margin))
    stack = lambda xs: np.stack(xs, 1)
    demos = SimpleNamespace(
        scenarios=scenarios,
        qpos=stack(qpos),
        obs=stack(obs),
        masks=np.ones_like(stack(masks)),  # every action counts in the softmax
        actions=np.tile(actions, (2, 1)),
        valid=np.ones((2, len(SCRIPT)), bool),
        tipping=stack(tipping),  # (2, T + 1) each state's smallest tipping margin so far
    )
    return demos, jax.tree.map(lambda *xs: np.stack(xs, 1), *arms), step, state


def test_dynamic_rollout_poses_are_the_environments(hydraulic, episodes):
    """From a state where the swing is still turning, holding each action through the env's
    steps gives the poses ``hold_rollout`` (the dynamic lookahead's rollout) predicts; the
    kinematic prediction is off by the swing's inertia."""
    demos, arms, step, _ = episodes
    e, t = 0, 8  # after 6 decisions of swing and 2 of boom up: the swing keeps turning
    arm = jax.tree.map(lambda x: jnp.asarray(x[e, t]), arms)
    assert abs(float(arm.qvel[0])) > 0.1
    scenario = demos.scenarios[e]
    model = hydraulic.physics_model(scenario)
    predicted, _ = jax.jit(hydraulic.hold_rollout, static_argnums=3)(
        model, arm, jnp.arange(NUM_ACTIONS), DYNAMIC.horizon
    )
    state = jax.vmap(hydraulic.reset)(jax.tree.map(lambda x: np.stack([x, x]), scenario))
    state = state.replace(data=jax.tree.map(lambda x: jnp.stack([x, x]), arm))
    kinematic_error = 0.0
    for pair in range(0, NUM_ACTIONS, 2):
        a = jnp.asarray([pair, min(pair + 1, NUM_ACTIONS - 1)], jnp.int32)
        s = state
        for k in range(1, DYNAMIC.horizon + 1):
            s = step(s, a)
            for i, ai in enumerate(np.asarray(a)):
                np.testing.assert_allclose(
                    s.data.qpos[i], predicted[ai, k], atol=1e-6, err_msg=f"{ACTIONS[ai]}, {k}"
                )
        held, _ = features.hold_action(hydraulic, arm.qpos, a, DYNAMIC.horizon)
        kinematic_error = max(kinematic_error, float(jnp.max(jnp.abs(held - s.data.qpos))))
    assert kinematic_error > 0.05  # radians: the kinematic rollout does not know the inertia


def test_dynamic_lookahead_differs_from_the_kinematic_one(hydraulic, episodes):
    """The two rollouts' features differ where the arm is moving; at rest they agree for boom
    and stick, whose drives are not limited (the valve's lag aside, centimetres), and the swing,
    torque-limited from the start, falls short of the kinematic swing by a metre or more."""
    demos, arms, _, _ = episodes
    one = jax.jit(
        lambda q, s, t, a, c: features.lookahead(hydraulic, q, s, t, c, arm=a),
        static_argnums=4,
    )
    kin = features.LookaheadConfig(horizon=4)
    pick = lambda e, t: (
        jnp.asarray(demos.qpos[e, t]),
        demos.scenarios[e],
        jnp.int32(t),
        jax.tree.map(lambda x: jnp.asarray(x[e, t]), arms),
    )
    moving_d, _ = one(*pick(0, 8), DYNAMIC)
    moving_k, _ = one(*pick(0, 8), kin)
    assert float(np.nanmax(np.abs(moving_d - moving_k))) > 0.5  # metres: the swing overshoots
    rest_d = np.asarray(one(*pick(1, 0), DYNAMIC)[0])
    rest_k = np.asarray(one(*pick(1, 0), kin)[0])
    boom_stick = [ACTIONS.index(a) for a in ("boom_up", "boom_down", "stick_in", "stick_out")]
    np.testing.assert_allclose(rest_d[boom_stick], rest_k[boom_stick], atol=0.15)
    swing = [ACTIONS.index(a) for a in ("swing_left", "swing_right")]
    assert float(np.nanmax(np.abs(rest_d[swing] - rest_k[swing]))) > 0.5


def test_demo_arm_states_replay_the_environments_valves(hydraulic, episodes):
    """``demo_arm_states`` rebuilds the valves' speeds from the actions and the rates from the
    observations: what the environment carried before each decision."""
    demos, arms, _, _ = episodes
    rebuilt = features.demo_arm_states(hydraulic, demos.qpos, demos.obs, demos.actions)
    np.testing.assert_allclose(rebuilt.act, arms.act, atol=1e-6)
    np.testing.assert_allclose(rebuilt.qvel, arms.qvel, atol=1e-7)
    assert np.abs(arms.act).max() > 0.5  # the swing's valve opened


def test_likelihood_gradient_through_the_machine_matches_central_differences(episodes):
    """d log L / d (payload, valve time constant, pressure limits) through ``mjx.step``, float64:
    ``jax.grad`` against central differences, each within 1e-4 relative; each matters."""
    demos, _, _, _ = episodes
    with jax.enable_x64(True):
        env64 = make_env(EnvConfig(dynamics="hydraulic"))
        assert env64.scene.physics_mjx_model.body_mass.dtype == jnp.float64
        f = scene_likelihood.make_scene_log_likelihood(
            demos, THETA, MODULES, env=env64, config=GRADIENT
        )
        params = {
            "payload_kg": jnp.asarray(demos.scenarios.payload_kg, jnp.float64),
            "valve_tau": jnp.asarray(env64.hydraulics.valve_tau, jnp.float64),
            "torque_limit": jnp.asarray(env64.hydraulics.torque_limit, jnp.float64),
        }
        value_and_grad = jax.jit(jax.value_and_grad(f))
        value, grads = value_and_grad(params)
        assert np.isfinite(float(value))
        rng = np.random.default_rng(0)
        for name, base in params.items():
            direction = rng.normal(size=np.shape(base))
            direction = direction / np.linalg.norm(direction)
            eps = 1e-6 * max(float(np.max(np.abs(base))), 1.0)
            step = eps * direction
            up, down = {**params, name: base + step}, {**params, name: base - step}
            fd = (value_and_grad(up)[0] - value_and_grad(down)[0]) / (2 * eps)
            analytic = float(jnp.sum(grads[name] * direction))
            assert abs(analytic) > 1e-9, name  # the parameter moves the likelihood
            assert analytic == pytest.approx(float(fd), rel=1e-4), name
    assert jnp.ones(1).dtype == jnp.float32  # x64 restored


def test_episodes_record_their_tipping_margin(hydraulic, episodes):
    """Each state carries the episode's smallest tipping margin so far: at reset the margin of
    the machine at rest, the tracks' half extents less the centre of mass's ground projection
    (from C's body positions ``xipos`` and masses, with the episode's payload); then never
    larger, and smaller once the swing's acceleration adds its reaction."""
    demos = episodes[0]
    m = hydraulic.mj_model
    d = mujoco.MjData(m)
    root = m.body("undercarriage").id
    payload = m.body("payload").id
    for e in range(2):
        scenario = demos.scenarios[e]
        model = copy.deepcopy(m)
        model.body_inertia[payload] *= float(scenario.payload_kg) / model.body_mass[payload]
        model.body_mass[payload] = float(scenario.payload_kg)
        d = mujoco.MjData(model)
        d.qpos[model.jnt_qposadr[:3]] = np.asarray(scenario.start_qpos, np.float64)
        mujoco.mj_forward(model, d)
        machine = model.body_rootid == root
        mass = model.body_mass[machine]
        centre = mass @ d.xipos[machine] / mass.sum()
        at_rest = np.min(hydraulic.support - np.abs(centre[:2]))
        margins = demos.tipping[e]
        assert margins[0] == pytest.approx(at_rest, abs=1e-4)
        assert np.all(np.isfinite(margins)) and np.all(np.diff(margins) <= 0)
        assert margins[-1] < margins[0] - 1e-3
