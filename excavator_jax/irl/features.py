"""Lookahead features: the psychological distances of every action, from a brief forward rollout.

For a state and each action, the arm is rolled forward ``horizon`` decisions holding that action
(joint stops clamp it; the rover moves along its straight path) and two distances come out per
scene object (``dataset.OBJECTS``: rock, rover, dump area, joint limits, the machine's body, the
truck):

* **spatial** (metres): Euclidean distance from the bucket to the object's surface where the
  action leads, at the end of the lookahead (``spatial_step``; 0 when touching or, for the dump
  area, inside it). One decision moves the bucket only a few decimetres, too little for the
  distances of different actions to differ much; the end of the lookahead is where the action
  is heading. For ``body`` it is the whole arm's clearance from the cab and the tracks
  (``collision.body_clearance``), for ``truck`` from the truck's bed and cab, for
  ``joint_limits`` the smallest margin of any joint to either end of its range, in **radians**;
* **temporal** (decisions): time until the first contact of the arm with the object, or until
  it comes within ``LookaheadConfig.contact_margin`` of a collider (for ``joint_limits``: a joint reaching a range end, from the commanded angles ``env.hold_target``
  before the stops clip them) along the lookahead, linearly interpolated between lookahead
  steps, so that it is differentiable almost everywhere; ``horizon + 1`` (the cap) when it does
  not happen within the lookahead, 0 when it already holds now. For the dump area it is the
  estimated time until the bucket's arrival: the crossing when it is within the lookahead, else
  extrapolated from the closing speed at the lookahead's end, ``arrival_cap`` when the bucket
  is not closing in (a potential that a motionless arm never improves: the ``progress``
  module's distance).

The demonstrations' likelihood as a function of the scene's and the machine's parameters, through
these features, is ``irl.scene_likelihood``.

With ``path`` settings, :func:`features_of_demos` adds the dump area's **path** distance
(decisions): the time to bring the bucket there along the shortest collision-free way, read from
a field over the arm's joint space where each action leads (``irl.path``; one field per episode).

Each action's future is rolled one of two ways (``LookaheadConfig.rollout``): ``"kinematic"``,
the joints at the commanded speed (``env.hold_action``: exact on the servo machine, whose arm
moves at the commanded speed), or ``"dynamic"``, through the machine's dynamics (the
environment's physics step, equal to ``mjx.step`` with the drive law's torques) from the current
joint angles, rates and valve states (``Env.hold_rollout``: on the hydraulic
machine, the lag, the limits and the payload; every action of every timestep in one jitted call).

The kinematic rollout's poses are placed either through ``mjx.kinematics`` on the MJX model (``kinematics="mjx"``, used
for demonstration datasets and for gradients with respect to the model) or through the same
kinematic chain in closed form (``"closed_form"``, used by agents acting thousands of episodes at
once). Both give the same numbers (tests check it).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Collection

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core.errors import InputError
from excavator_jax.core.host import entry_point, to_device
from excavator_jax.core.names import LOOKAHEADS
from excavator_jax.irl.dataset import OBJECTS, FeatureDataset
from excavator_jax.irl.path import PathConfig, action_path_distances, path_fields
from excavator_jax.sim import collision
from excavator_jax.sim.env import (
    NUM_ACTIONS,
    ArmState,
    Env,
    default_env,
    hold_action,
    hold_target,
)
from excavator_jax.sim.scene import arm_points, mjx, mjx_arm_points


@dataclasses.dataclass(frozen=True)
class LookaheadConfig:
    """Settings of the lookahead rollout.

    Attributes:
      horizon: decisions simulated holding each action (0.8 s at the default 0.1 s decisions).
      kinematics: ``"closed_form"`` or ``"mjx"`` (see the module docstring).
      spatial_step: lookahead step at which the spatial distance is taken (``None``: the end of
        the horizon; 1: right after one decision).
      arrival_cap: decisions, the dump area's temporal distance when the bucket neither arrives
        within the horizon nor still approaches the dump area at its end (the estimate's
        ceiling; the episode's length by default).
      contact_margin: metres; the temporal distance of a collider (the rock, the rover, the
        truck, the body) is the time until the arm comes within this of it. The lookahead sees
        the poses at the decisions' ends only, and between two clear ones the arm can graze a
        collider (``experiments/collision_audit.py``: every greedy collision of the paper's
        agent under ``no_obstacles``, up to 1.3 cm deep, inside one decision); 0 is the paper's
        contact itself.
      rollout: ``"kinematic"`` or ``"dynamic"`` (``names.LOOKAHEADS``, the module docstring).
    """

    horizon: int = 8
    kinematics: str = "closed_form"
    spatial_step: int | None = None
    arrival_cap: float = 150.0
    contact_margin: float = 0.0
    rollout: str = "kinematic"

    def __post_init__(self) -> None:
        if self.rollout not in LOOKAHEADS:
            raise InputError(
                f"lookahead: expected one of {', '.join(LOOKAHEADS)}, got {self.rollout!r}"
            )

    @property
    def cap(self) -> float:
        """Temporal distance reported when nothing happens within the horizon, decisions."""
        return float(self.horizon + 1)


def lookahead_to_dict(config: LookaheadConfig) -> dict:
    """The settings that shape the features, JSON-ready (the kinematics backend does not)."""
    return {
        "horizon": int(config.horizon),
        "spatial_step": None if config.spatial_step is None else int(config.spatial_step),
        "arrival_cap": float(config.arrival_cap),
        "contact_margin": float(config.contact_margin),
        "rollout": config.rollout,
    }


def lookahead_from_dict(d: dict, kinematics: str = "closed_form") -> LookaheadConfig:
    """Inverse of :func:`lookahead_to_dict`, validated.

    Raises:
      InputError: a key missing or unknown, or a value out of range.
    """
    keys = set(lookahead_to_dict(LookaheadConfig()))
    # Fits written before the contact margin (the dynamic rollout) existed have none: theirs is
    # 0 (kinematic).
    d = dict({"contact_margin": 0.0, "rollout": "kinematic"}, **d) if isinstance(d, dict) else d
    if not isinstance(d, dict) or set(d) != keys:
        raise InputError(f"lookahead: expected an object with keys {sorted(keys)}, got {d!r}")
    horizon, step, cap = d["horizon"], d["spatial_step"], d["arrival_cap"]
    margin = d["contact_margin"]
    if not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1:
        raise InputError(f"lookahead.horizon: expected a positive integer, got {horizon!r}")
    if step is not None and (not isinstance(step, int) or not 0 <= step <= horizon):
        raise InputError(f"lookahead.spatial_step: expected null or 0..{horizon}, got {step!r}")
    if not isinstance(cap, (int, float)) or not cap > horizon:
        raise InputError(f"lookahead.arrival_cap: expected a number above {horizon}, got {cap!r}")
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0 <= margin < 1:
        raise InputError(f"lookahead.contact_margin: expected metres in [0, 1), got {margin!r}")
    if d["rollout"] not in LOOKAHEADS:
        raise InputError(
            f"lookahead.rollout: expected one of {', '.join(LOOKAHEADS)}, got {d['rollout']!r}"
        )
    return LookaheadConfig(horizon, kinematics, step, float(cap), float(margin), d["rollout"])


def _first_crossing(s: jax.Array, cap: float) -> jax.Array:
    """Interpolated index of the first step where ``s`` drops to ≤ 0.

    Args:
      s: ``(..., H + 1)`` signed distances at lookahead steps 0..H (step 0 is now).
      cap: value when ``s`` stays positive.

    Returns:
      ``(...)`` decisions until the crossing: 0 if ``s[..., 0] <= 0``.
    """
    positive = s > 0
    alive = jnp.cumprod(positive, axis=-1)  # all positive up to and including k
    before, after = s[..., :-1], s[..., 1:]
    first = alive[..., :-1] * (1 - positive[..., 1:])  # (..., H): one-hot of the first crossing
    frac = jnp.clip(before / jnp.where(first > 0, before - after, 1.0), 0.0, 1.0)
    steps = jnp.arange(s.shape[-1] - 1, dtype=s.dtype)
    crossed = jnp.sum(first * (steps + frac), -1)
    never = alive[..., -1]
    out = jnp.where(never > 0, cap, crossed)
    return jnp.where(positive[..., 0], out, 0.0)


def joint_margin(env: Env, q: jax.Array) -> jax.Array:
    """``(...)`` radians: the smallest margin of any joint of ``q`` ``(..., 3)`` to its range ends.

    Negative where a joint is beyond its range (commanded angles, ``env.hold_target``).
    """
    return jnp.min(jnp.minimum(q - env.arm.lower, env.arm.upper - q), axis=-1)


def _arrival_estimate(gap: jax.Array, within: jax.Array, config: LookaheadConfig) -> jax.Array:
    """Estimated decisions until the bucket arrives in the dump area, holding the action.

    Within the horizon it is the interpolated crossing (``within``); beyond it, the gap left at
    the lookahead's end over the closing speed of its last step, ``H + gap_H / (gap_{H-1} -
    gap_H)``; ``arrival_cap`` when the action does not close in at the end (or the estimate
    exceeds it).

    Args:
      gap: ``(..., H + 1)`` the bucket's signed distance to the dump area at the lookahead steps.
      within: ``(...)`` the first-crossing distance (``config.cap`` when none).
    """
    h = config.horizon
    closing = gap[..., h - 1] - gap[..., h]  # metres per decision
    beyond = h + gap[..., h] / jnp.where(closing > 0, closing, 1.0)
    beyond = jnp.where(closing > 0, jnp.minimum(beyond, config.arrival_cap), config.arrival_cap)
    return jnp.where(within < config.cap, within, beyond)


def _bucket_surface_distances(bucket, poses, env: Env) -> dict[str, jax.Array]:
    """Distances, metres, from the bucket sphere to the rock's, the rover's and the dump area's
    surfaces (≥ 0), each ``(...)``."""
    r = env.arm.bucket_radius
    rock = jnp.linalg.norm(bucket - poses.rock_centre, axis=-1) - poses.rock_radius - r
    rover = (
        collision.box_sdf(
            bucket, poses.rover_centre, poses.rover_yaw, jnp.asarray(env.objects.rover_half)
        )
        - r
    )
    dump = collision.dump_sdf(bucket, poses, env.objects)
    return {k: jnp.maximum(v, 0.0) for k, v in (("rock", rock), ("rover", rover), ("dump", dump))}


def _signed_events(points, poses, env: Env, objects: frozenset[str]) -> dict[str, jax.Array]:
    """Signed distances, metres, each ``(...)``, of those of ``objects`` that are arm events: the
    arm's clearance from the rock, the rover, the truck and the machine's body, and the bucket's
    distance to the dump area. Only what is asked for is computed, the boxes in one call."""
    boxes = tuple(name for name in ("rover", "truck", "body") if name in objects)
    events = collision.box_clearances(points, poses, env.arm, env.objects, boxes) if boxes else {}
    if "rock" in objects:
        events["rock"] = collision.rock_clearance(points, poses, env.arm)
    if "dump" in objects:
        events["dump"] = collision.dump_sdf(points[..., 3, :], poses, env.objects)
    return events


def lookahead(
    env: Env,
    qpos: jax.Array,
    scenario,
    t: jax.Array,
    config: LookaheadConfig = LookaheadConfig(),
    mjx_model: mjx.Model | None = None,
    objects: Collection[str] = OBJECTS,
    arm: ArmState | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Spatial and temporal distances of all actions from one state.

    Args:
      env: the environment (geometry and speeds).
      qpos: ``(3,)`` joint angles, radians.
      scenario: the episode's ``Scenarios`` (single).
      t: decisions taken so far (sets the rover's position).
      config: horizon and kinematics backend.
      mjx_model: with ``kinematics="mjx"``, optionally a modified MJX model (gradients).
      objects: the objects whose distances are computed (an agent asks only for its modules'
        objects); the others' columns are NaN.
      arm: with ``rollout="dynamic"``, the arm's state (``qpos`` its joint angles, ``qvel``,
        and on the hydraulic machine the valves' speeds ``act``); with ``mjx_model``, the
        dynamic rollout steps that model of the arm's dynamics instead of
        ``scene.physics_mjx_model`` (gradients with respect to its fields: the valve's time
        constant, the pressure limits; the payload is the scenario's ``payload_kg``).

    Returns:
      ``(spatial, temporal)``, each ``(NUM_ACTIONS, K)`` with ``K = len(OBJECTS)``: metres and
      decisions.
    """
    return _lookahead(env, qpos, scenario, t, config, mjx_model, frozenset(objects), arm)


# Jitted (the environment, the configuration and the objects static): from the host, one program
# per shape of the state; within a jitted function, traced into it.
@entry_point("env", "config", "objects")
def _lookahead(env, qpos, scenario, t, config, mjx_model, objects, arm):
    dt = env.config.decision_dt
    h = config.horizon
    steps = jnp.arange(h + 1, dtype=jnp.float32)  # 0 = now
    actions = jnp.arange(NUM_ACTIONS)[:, None]
    if config.rollout == "dynamic":
        if arm is None:
            raise InputError("lookahead: the dynamic rollout needs the arm's state (arm=...)")
        model = env.physics_model(scenario, mjx_model)
        q, _ = env.hold_rollout(model, arm, jnp.arange(NUM_ACTIONS), h)  # (A, H+1, 3)
        target = q  # where the dynamics leave the joints (stopped at the ranges' ends)
    else:
        q, _ = hold_action(env, qpos, actions, steps[None, :])  # (A, H+1, 3)
        target = hold_target(env, qpos, actions, steps[None, :])  # unclipped
    if config.kinematics == "mjx" and config.rollout == "kinematic":
        fk = jax.vmap(jax.vmap(lambda qq: mjx_arm_points(env.scene, qq, mjx_model)))
        points = fk(q)
    elif config.kinematics in ("closed_form", "mjx"):
        points = arm_points(q, env.arm)
    else:
        raise InputError(f"kinematics: expected 'closed_form' or 'mjx', got {config.kinematics!r}")
    times = (jnp.asarray(t, jnp.float32) + steps) * dt  # (H+1,)
    poses = env.poses(scenario, times)  # leading (H+1,), broadcast over actions
    k = h if config.spatial_step is None else config.spatial_step
    surfaces = _bucket_surface_distances(
        points[:, k, 3, :], jax.tree.map(lambda x: x[k], poses), env
    )
    names = [o for o in OBJECTS if o in objects]
    events = _signed_events(points, poses, env, objects)  # each (A, H+1)
    if "joint_limits" in objects:
        events["joint_limits"] = joint_margin(env, target)  # radians
    margin = {o: config.contact_margin for o in collision.COLLIDERS}
    near = [events[o] - margin.get(o, 0.0) for o in names]
    crossing = _first_crossing(jnp.stack(near, -2), config.cap)  # (A, K')
    temporal = {o: crossing[:, i] for i, o in enumerate(names)}
    if "dump" in temporal:
        temporal["dump"] = _arrival_estimate(events["dump"], temporal["dump"], config)
    spatial = {
        o: surfaces[o] if o in surfaces else jnp.maximum(events[o][:, k], 0.0) for o in names
    }
    missing = jnp.full((NUM_ACTIONS,), jnp.nan, jnp.float32)
    return tuple(jnp.stack([d.get(o, missing) for o in OBJECTS], -1) for d in (spatial, temporal))


def features_of_states(
    env: Env,
    qpos: jax.Array,
    t: jax.Array,
    scenario,
    config: LookaheadConfig = LookaheadConfig(),
    arms: ArmState | None = None,
    mjx_model: mjx.Model | None = None,
    objects: Collection[str] = OBJECTS,
) -> tuple[jax.Array, jax.Array]:
    """Lookahead features of a batch of states of one episode.

    Args:
      qpos: ``(T, 3)``; t: ``(T,)`` decisions; scenario: single ``Scenarios``.
      arms: for the dynamic rollout, the states' ``ArmState`` (``(T, 3)`` leaves).
      mjx_model, objects: passed to :func:`lookahead`.

    Returns:
      spatial, temporal: ``(T, NUM_ACTIONS, K)``.
    """
    one = functools.partial(lookahead, env, config=config, mjx_model=mjx_model, objects=objects)
    if arms is None:
        return jax.vmap(lambda q, tt: one(q, scenario, tt))(qpos, t)
    return jax.vmap(lambda q, tt, a: one(q, scenario, tt, arm=a))(qpos, t, arms)


def make_features_fn(
    env: Env,
    config: LookaheadConfig = LookaheadConfig(kinematics="mjx"),
    objects: Collection[str] = OBJECTS,
):
    """``f(qpos (E, T, 3), t (E, T), scenarios (E,), arms=None, mjx_model=None) -> (spatial,
    temporal)``, ``(E, T, A, K)``.

    One call computes the features of every action at every timestep of every episode; jit it.
    The dynamic rollout needs every state's ``ArmState`` (``arms``, ``(E, T, 3)`` leaves:
    ``demo_arm_states``). Only ``objects``' distances are computed (the others are NaN).
    """

    def features(qpos, t, scenarios, arms=None, mjx_model=None):
        states = functools.partial(features_of_states, env, config=config, objects=objects)
        if arms is None:
            return jax.vmap(lambda q, tt, s: states(q, tt, s, mjx_model=mjx_model))(
                qpos, t, scenarios
            )
        return jax.vmap(lambda q, tt, s, a: states(q, tt, s, arms=a, mjx_model=mjx_model))(
            qpos, t, scenarios, arms
        )

    return features


def make_rows_features_fn(
    env: Env,
    config: LookaheadConfig = LookaheadConfig(kinematics="mjx"),
    objects: Collection[str] = OBJECTS,
):
    """``f(qpos (M, 3), t (M,), scenarios (M,), arms=None, mjx_model=None) -> (spatial,
    temporal)`` of ``(M, A, K)``.

    One row per state, each with its own scenario: the layout for demonstration sets, where only
    the recorded (non-padding) timesteps need features. The dynamic rollout needs each row's
    arm state (``arms``, an ``ArmState`` of ``(M, 3)`` leaves: ``demo_arm_states``). Only
    ``objects``' distances are computed (the others are NaN); ``mjx_model`` is passed to
    :func:`lookahead`.
    """
    one = functools.partial(lookahead, env, config=config, objects=objects)

    def features(qpos, t, scenarios, arms=None, mjx_model=None):
        if arms is None:
            return jax.vmap(lambda q, tt, s: one(q, s, tt, mjx_model=mjx_model))(qpos, t, scenarios)
        return jax.vmap(lambda q, tt, s, a: one(q, s, tt, arm=a, mjx_model=mjx_model))(
            qpos, t, scenarios, arms
        )

    return features


def demo_arm_states(env: Env, qpos: np.ndarray, obs: np.ndarray, actions: np.ndarray) -> ArmState:
    """``ArmState`` of ``(E, T, 3)`` leaves: the arm's state before each recorded decision, what
    the dynamic rollout starts from. The joint rates are the observation's (``OBS_FIELDS``); the
    hydraulic valves' speeds follow from the actions alone (each decision's command, filtered
    over ``decision_dt``: ``hydraulics.valve_speed``), from closed valves at the start."""
    qvel = np.asarray(obs)[..., 3:6].astype(np.float32)
    zeros = np.zeros_like(qvel)
    if not env.hydraulic:
        return ArmState(qpos=np.asarray(qpos, np.float32), qvel=qvel, ctrl=zeros)
    commands = np.asarray(env.velocities)[np.asarray(actions)]  # (E, T, 3)
    decay = np.exp(-env.config.decision_dt / np.asarray(env.hydraulics.valve_tau, np.float32))
    valve = zeros.copy()
    for t in range(1, valve.shape[1]):
        valve[:, t] = commands[:, t - 1] + (valve[:, t - 1] - commands[:, t - 1]) * decay
    return ArmState(qpos=np.asarray(qpos, np.float32), qvel=qvel, ctrl=zeros, act=valve)


#: Rows are padded to a multiple of this, so datasets of similar size share one compilation.
_ROW_BLOCK = 512


@functools.partial(jax.jit, static_argnames=("env", "config"))
def _rows_features(qpos, t, scenarios, arms, *, env: Env, config: LookaheadConfig):
    return make_rows_features_fn(env, config)(qpos, t, scenarios, arms)


@functools.partial(jax.jit, static_argnames=("env", "config"))
def _rows_path(qpos, episode, scenarios, *, env: Env, config: PathConfig):
    heights = jax.vmap(env.terrain_heights)(scenarios)
    fields = path_fields(env, scenarios, heights, config)  # (E, S, B, K)
    return jax.vmap(lambda e, q: action_path_distances(env, fields[e], q, config))(episode, qpos)


def _path_of_rows(scenarios, qpos, episode, env: Env, config: PathConfig) -> np.ndarray:
    """``(M, A)`` the path distances of rows ``qpos`` ``(M, 3)`` of episodes ``episode``: one
    field per episode. Episodes are padded to a multiple of 16 (with copies of the first), so
    sets of similar size share one compiled pass, as the rows do."""
    count = int(np.ceil(np.shape(scenarios.rock_radius)[0] / 16) * 16)
    resize = lambda x: to_device(np.resize(np.asarray(x), (count,) + np.shape(x)[1:]))
    padded = jax.tree.map(resize, scenarios)
    index = to_device(episode, np.int32)
    return np.asarray(_rows_path(qpos, index, padded, env=env, config=config))


def features_of_demos(
    demos,
    env: Env | None = None,
    config: LookaheadConfig = LookaheadConfig(kinematics="mjx"),
    path: PathConfig | None = None,
) -> FeatureDataset:
    """The ``FeatureDataset`` of a demonstration set, in one jitted call.

    ``demos`` is anything with the fields of ``demos.Demos`` this needs: ``scenarios`` ``(E,)``,
    ``qpos`` ``(E, T, 3)``, ``masks`` ``(E, T, A)``, ``actions`` and ``valid`` ``(E, T)`` (and
    for the dynamic rollout ``obs``, whose joint rates it starts from: ``demo_arm_states``). Only
    recorded timesteps are computed; padding timesteps hold zeros (and ``valid`` False). One
    compiled function serves every set of similar size (rows padded to a multiple of 512).
    With ``path`` settings, the dump area's path distances too (``FeatureDataset.path``: one
    field per episode, ``irl.path``); without, ``path`` is None.
    """
    env = env or default_env()
    valid = np.asarray(demos.valid)
    episode, step = np.nonzero(valid)
    rows = int(np.ceil(max(episode.size, 1) / _ROW_BLOCK) * _ROW_BLOCK)
    episode_p, step_p = np.resize(episode, rows), np.resize(step, rows)
    scenarios = jax.tree.map(lambda x: to_device(np.asarray(x)[episode_p]), demos.scenarios)
    qpos_rows = to_device(demos.qpos[episode_p, step_p])
    arms = None
    if config.rollout == "dynamic":
        states = demo_arm_states(env, demos.qpos, demos.obs, demos.actions)
        arms = jax.tree.map(lambda x: to_device(np.asarray(x)[episode_p, step_p]), states)
    spatial_rows, temporal_rows = _rows_features(
        qpos_rows,
        to_device(step_p, np.int32),
        scenarios,
        arms,
        env=env,
        config=config,
    )
    shape = valid.shape + tuple(spatial_rows.shape[1:])
    spatial = np.zeros(shape, np.float32)
    temporal = np.zeros(shape, np.float32)
    spatial[episode, step] = np.asarray(spatial_rows)[: episode.size]
    temporal[episode, step] = np.asarray(temporal_rows)[: episode.size]
    distances = None
    if path is not None:
        rows_path = _path_of_rows(demos.scenarios, qpos_rows, episode_p, env, path)
        distances = np.zeros(valid.shape + (NUM_ACTIONS,), np.float32)
        distances[episode, step] = rows_path[: episode.size]
    return FeatureDataset(
        spatial=spatial,
        temporal=temporal,
        allowed=np.asarray(demos.masks),
        actions=np.asarray(demos.actions),
        valid=valid,
        path=distances,
    )


__all__ = [
    "OBJECTS",
    "demo_arm_states",
    "LookaheadConfig",
    "features_of_demos",
    "features_of_states",
    "joint_margin",
    "lookahead",
    "lookahead_from_dict",
    "lookahead_to_dict",
    "make_features_fn",
    "make_rows_features_fn",
]
