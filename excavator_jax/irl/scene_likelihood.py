"""The demonstrations' log-likelihood as a function of the scene and of the machine, through the
lookahead.

For fixed demonstrations and a fixed θ, :func:`make_scene_log_likelihood` recomputes the
lookahead features (``irl.features``) with scene parameters replaced (the rock, the rover, the
truck, the payload) and, under the dynamic rollout on the hydraulic machine, the machine's own
(the valves' time constants, the pressure limits: fields of the MJX model the hydraulic physics
step reads, ``hydraulics.physics_step``), so that ``jax.grad`` tells how the demonstrations'
likelihood moves with each.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core.errors import InputError
from excavator_jax.irl.features import LookaheadConfig, demo_arm_states, make_rows_features_fn
from excavator_jax.irl.likelihood import masked_log_softmax, pair_distances, pair_owners, q_values
from excavator_jax.irl.modules import default_modules
from excavator_jax.sim.env import NUM_ACTIONS, Env, default_env
from excavator_jax.sim.scene import mjx

__all__ = ["MACHINE_PARAMETERS", "SCENE_PARAMETERS", "make_scene_log_likelihood"]


#: The machine's parameters ``make_scene_log_likelihood`` can differentiate with respect to under
#: the dynamic rollout on the hydraulic machine: the valves' time constants (seconds) and the
#: drives' pressure limits (N m), each a scalar (for every drive) or ``(3,)``, fields of the MJX
#: model of the arm's dynamics (``hydraulics.physics_step``).
MACHINE_PARAMETERS: tuple[str, ...] = ("valve_tau", "torque_limit")

#: Scene parameters ``make_scene_log_likelihood`` can differentiate with respect to.
SCENE_PARAMETERS: tuple[str, ...] = (
    "rock_xy",
    "rock_radius",
    "rover_xy",
    "rover_heading",
    "rover_speed",
    "truck_xy",
    "truck_yaw",
    "payload_kg",
)


def make_scene_log_likelihood(
    demos,
    theta,
    modules=None,
    env: Env | None = None,
    config: LookaheadConfig = LookaheadConfig(kinematics="mjx"),
):
    """The demonstrations' log-likelihood as a function of scene parameters, through the MJX lookahead.

    For fixed demonstrations (joint angles, actions, masks) and fixed θ, the features are
    recomputed from the scene with the given parameters replaced, so ``jax.grad`` tells how the
    fit would change had the rock (or the rover, or the truck) been elsewhere. Under the dynamic
    rollout on the hydraulic machine, the payload (``payload_kg``) and the machine's
    ``MACHINE_PARAMETERS`` enter through the physics step: the demonstrations' likelihood as a
    function of the machine's physics.

    Args:
      demos: a demonstration set.
      theta: θ, ``{"r", "gamma", "eta"}`` constrained.
      modules: the reward's modules (the paper's two if None).
      env: the environment (the default one if None).
      config: lookahead settings (MJX kinematics by default).

    Returns:
      ``f(overrides) -> scalar`` where ``overrides`` maps names in ``SCENE_PARAMETERS`` to arrays
      shaped like the demos' scenario fields (``(E, 2)`` or ``(E,)``), and (dynamic rollout,
      hydraulic machine) names in ``MACHINE_PARAMETERS`` to a scalar or ``(3,)``.
    """
    env = env or default_env()
    modules = tuple(default_modules() if modules is None else modules)
    base = jax.tree.map(jnp.asarray, demos.scenarios)
    num_t = demos.actions.shape[1]
    # One row per recorded decision (the padding's timesteps would be computed, and
    # differentiated, for nothing).
    episode, step = np.nonzero(np.asarray(demos.valid))
    qpos = jnp.asarray(np.asarray(demos.qpos)[episode, step])
    t = jnp.asarray(step, jnp.int32)
    mask = jnp.asarray(np.asarray(demos.masks)[episode, step])
    onehot = jax.nn.one_hot(jnp.asarray(np.asarray(demos.actions)[episode, step]), NUM_ACTIONS)
    rows = jnp.asarray(episode, jnp.int32)
    theta = {k: jnp.asarray(v, jnp.float32) for k, v in theta.items()}
    unit = jnp.asarray([m.unit_reward for m in modules], jnp.float32)
    owner = pair_owners(modules)
    # Only the distances the modules read (the others would be computed and differentiated for
    # nothing).
    features = make_rows_features_fn(env, config, {o for m in modules for o in m.objects})
    dynamic = config.rollout == "dynamic"
    arms = None
    if dynamic:
        states = demo_arm_states(env, demos.qpos[:, :num_t], demos.obs[:, :num_t], demos.actions)
        arms = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[episode, step]), states)
    known = SCENE_PARAMETERS + (MACHINE_PARAMETERS if dynamic and env.hydraulic else ())

    def log_likelihood(overrides):
        unknown = set(overrides) - set(known)
        if unknown:
            raise InputError(f"scene parameters: unknown {sorted(unknown)}; expected {known}")
        machine = {k: v for k, v in overrides.items() if k in MACHINE_PARAMETERS}
        scenarios = base.replace(**{k: v for k, v in overrides.items() if k not in machine})
        model = _machine_model(env, machine) if machine else None
        row_scenarios = jax.tree.map(lambda x: x[rows], scenarios)
        spatial, temporal = features(qpos, t, row_scenarios, arms, model)
        dist = pair_distances(modules, spatial, temporal)  # (P, M, A)
        q = q_values(theta["r"], jnp.log(theta["gamma"]), dist, owner, unit)  # (M, A)
        logp = masked_log_softmax(q / theta["eta"], mask)
        return jnp.sum(onehot * logp)

    return log_likelihood


def _machine_model(env: Env, machine: dict) -> mjx.Model:
    """The MJX model of the arm's dynamics with ``MACHINE_PARAMETERS`` replaced."""
    model = env.scene.physics_mjx_model
    if "valve_tau" in machine:
        tau = jnp.broadcast_to(jnp.asarray(machine["valve_tau"]), (model.nu,))
        model = model.replace(actuator_dynprm=model.actuator_dynprm.at[:, 0].set(tau))
    if "torque_limit" in machine:
        limit = jnp.broadcast_to(jnp.asarray(machine["torque_limit"]), (model.nu,))
        model = model.replace(actuator_forcerange=jnp.stack([-limit, limit], -1))
    return model
