"""The excavator swing environment: pure ``reset``/``step`` over an MJX scene, Brax-style.

One decision holds one of seven discrete actions (``ACTIONS``) for ``decision_dt`` seconds,
integrated by MJX in ``substeps`` contact-free physics steps (velocity servos, lunar gravity).
After every substep the arm's signed clearances to the rock, the rover, the truck, the terrain
and the machine's own body (tracks and cab) are evaluated (``collision``): an episode ends on a
collision (failure), when the bucket's centre enters the dump area without a collision
(success), or after ``max_decisions`` decisions (timeout). A finished episode stays frozen, so
batches of different lengths step together.

Positions are computed in closed form from ``qpos`` (``scene.arm_points``). An episode carries
the arm's ``qpos``, ``qvel`` and ``ctrl`` (``ArmState``), not ``mjx.Data``: ``Env.physics_data``
rebuilds the ``mjx.Data`` a physics step reads (call ``mjx.kinematics`` on it for ``xpos``).

Everything is a pure function of arrays: ``jax.jit(env.step)`` and ``jax.vmap(env.step)`` work,
and the environment object only carries static configuration (the compiled model and geometry).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from excavator_jax.core.errors import InputError
from excavator_jax.core.host import to_device
from excavator_jax.core.names import ACTIONS, NUM_ACTIONS
from excavator_jax.core.names import NOOP as NOOP  # re-exported: the agents import it from here
from excavator_jax.sim import collision, hydraulics, motion, terrain
from excavator_jax.sim.config import MASKS as MASKS
from excavator_jax.sim.config import EnvConfig

# Re-exported: the mask variants and the kinematic hold are the environment's vocabulary.
from excavator_jax.sim.masks import MASK_COLLIDERS as MASK_COLLIDERS
from excavator_jax.sim.masks import allowed_actions
from excavator_jax.sim.masks import checked_colliders as checked_colliders
from excavator_jax.sim.masks import episode_checked as episode_checked
from excavator_jax.sim.motion import hold_action as hold_action
from excavator_jax.sim.motion import hold_target as hold_target
from excavator_jax.sim.scenarios import Scenarios, scene_poses, validate_scenarios
from excavator_jax.sim.scene import Scene, arm_points, make_scene, mjx

#: Commanded joint velocity of each action as a fraction of the joint's speed limit, over
#: (swing, boom, stick). Stick "in" folds the stick towards the machine (angle decreases);
#: swing "left" is counter-clockwise seen from above.
_DIRECTIONS: dict[str, tuple[int, int, int]] = {
    "boom_up": (0, 1, 0),
    "boom_down": (0, -1, 0),
    "stick_in": (0, 0, -1),
    "stick_out": (0, 0, 1),
    "swing_left": (1, 0, 0),
    "swing_right": (-1, 0, 0),
    "no_op": (0, 0, 0),
}
#: ``(NUM_ACTIONS, 3)`` float32, the rows of ``_DIRECTIONS`` in the order of ``ACTIONS``.
ACTION_DIRECTIONS = np.array([_DIRECTIONS[a] for a in ACTIONS], dtype=np.float32)

#: Layout of the observation vector (what an operator sees), in order, with sizes.
OBS_FIELDS: tuple[tuple[str, int], ...] = (
    ("qpos", 3),  # swing, boom, stick angles, radians
    ("qvel", 3),  # their rates, rad/s
    ("rock_rel", 3),  # rock centre minus bucket centre, metres
    ("rock_radius", 1),  # metres
    ("rover_rel", 3),  # rover centre minus bucket centre, metres
    ("rover_vel", 2),  # rover velocity, m/s
    ("dump_rel", 3),  # dump-area centre minus bucket centre, metres
)
OBS_SIZE = sum(size for _, size in OBS_FIELDS)


@struct.dataclass
class ArmState:
    """What the arm's next physics step reads, ``(3,)`` each: joint angles ``qpos``, rates
    ``qvel``, the actuators' ``ctrl`` (the servos' targets; the hydraulic drives' torques) and,
    on the hydraulic machine, the valves' speeds ``act`` (``sim.hydraulics``; None on the servo
    machine). The arm's dynamics has no contacts, constraints or mocap bodies, so ``mjx.step``
    computes the rest of ``mjx.Data`` from these (``Env.physics_data``): 3 or 4 arrays per
    episode instead of 84 for a pool to copy and scatter."""

    qpos: jax.Array
    qvel: jax.Array
    ctrl: jax.Array
    act: jax.Array | None = None


@struct.dataclass
class State:
    """Environment state of one episode (add leading axes with ``vmap``).

    Attributes:
      data: the arm's :class:`ArmState` (joint angles ``qpos``, rates ``qvel``, servo targets
        ``ctrl``).
      obs: ``(OBS_SIZE,)`` observation, see ``OBS_FIELDS``.
      allowed: ``(NUM_ACTIONS,)`` bool, the actions allowed in this state (the action mask).
      done: episode over (success, collision or timeout).
      success: the bucket reached the dump area without a collision.
      collided: an arm part penetrated a collider.
      collided_with: ``(len(COLLIDERS),)`` bool over ``collision.COLLIDERS``.
      timed_out: reached ``max_decisions`` without success or collision.
      checked: ``(len(COLLIDERS),)`` bool, the colliders this episode's action mask checks
        (``MASK_COLLIDERS`` of its mask variant).
      t: decisions taken, int32.
      path_length: metres the bucket's centre has travelled.
      min_clearance: smallest clearance so far from the rock and the rover, metres.
      tipping_margin: on the hydraulic machine, metres, the smallest tipping margin so far
        (``motion.tipping_margin``: the moment about the tracks' edges their contacts must
        give, per the machine's weight; negative, it would tip); NaN on the servo machine.
      scenario: the episode's scene parameters.
      heights: ``(rows, cols)`` terrain heights, metres.
      flatness: ``(rows, cols)`` the terrain's ``terrain.flatness`` (the collision check's bound
        on the distance to the ground), computed once at reset.
    """

    data: ArmState
    obs: jax.Array
    allowed: jax.Array
    done: jax.Array
    success: jax.Array
    collided: jax.Array
    collided_with: jax.Array
    timed_out: jax.Array
    checked: jax.Array
    t: jax.Array
    path_length: jax.Array
    min_clearance: jax.Array
    tipping_margin: jax.Array
    scenario: Scenarios
    heights: jax.Array
    flatness: jax.Array

    @property
    def qpos(self) -> jax.Array:
        return self.data.qpos


class _Substep(NamedTuple):
    """What ``Env.step`` carries from one physics substep to the next."""

    arm: ArmState
    bucket: jax.Array  # (3,) bucket centre, metres
    path_length: jax.Array  # () metres so far
    tipping_margin: jax.Array  # () metres, smallest so far (NaN on the servo machine)


class Env:
    """The lunar excavator swing environment.

    Build with ``make_env()``. ``reset(scenario) -> State``, ``step(state, action) -> State`` and
    ``action_mask(state) -> bool[NUM_ACTIONS]`` are pure and jit-/vmap-able.
    """

    num_actions = NUM_ACTIONS
    observation_size = OBS_SIZE

    def __init__(self, scene: Scene, config: EnvConfig, dem: np.ndarray | None = None):
        self.scene = scene
        self.config = config
        self.objects = collision.object_geometry(scene.mj_model)
        self.arm = scene.geometry
        timestep = float(scene.mj_model.opt.timestep)
        self.substeps = int(round(config.decision_dt / timestep))
        if self.substeps < 1 or abs(self.substeps * timestep - config.decision_dt) > 1e-6:
            raise InputError(
                f"decision_dt: {config.decision_dt} s is not a multiple of the model's "
                f"timestep {timestep} s"
            )
        self.dem = None if dem is None else terrain.validate_dem(dem, config.terrain)
        speed = np.asarray(self.arm.joint_speed, np.float32)
        self.velocities = to_device(ACTION_DIRECTIONS * speed)  # (NUM_ACTIONS, 3) rad/s
        if scene.dynamics != config.dynamics:
            raise InputError(
                f"dynamics: the config asks for {config.dynamics!r}, the scene's MJCF is a "
                f"{scene.dynamics!r} machine"
            )
        self.hydraulics = (
            hydraulics.hydraulics_of(scene.physics_mj_model) if self.hydraulic else None
        )
        self.braking = (
            hydraulics.braking_bounds(scene.physics_mj_model, self.hydraulics)
            if self.hydraulic
            else None
        )
        # The tracks' footprint: the support the tipping margin is measured against.
        self.support = hydraulics.support_extents(scene.mj_model) if self.hydraulic else None
        # ``reset`` and ``step`` trace their bodies once per environment and argument shapes:
        # every program that steps this environment (each policy's pool, the tests' many
        # programs) reuses the traced physics (inlined by the compiler: the same compiled code).
        self._reset_traced = jax.jit(self._reset)
        self._step_traced = jax.jit(self._step)

    @property
    def hydraulic(self) -> bool:
        """Whether this is the hydraulic machine (``EnvConfig.dynamics``)."""
        return self.config.dynamics == "hydraulic"

    @property
    def mj_model(self) -> mujoco.MjModel:
        """The whole scene's MuJoCo model (of the hydraulic machine when ``dynamics`` is
        ``"hydraulic"``: step it with ``mujoco.mj_step``)."""
        return self.scene.mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        """The whole scene's MJX model (its kinematics and gradients); ``step`` integrates the
        arm's dynamics alone, ``scene.physics_mjx_model``."""
        return self.scene.mjx_model

    def physics_data(self, arm: ArmState) -> mjx.Data:
        """The ``mjx.Data`` of the arm's dynamics at ``arm``, for ``mjx.step`` (which recomputes
        everything else in it)."""
        data = mjx.make_data(self.scene.physics_mjx_model)
        return data.replace(qpos=arm.qpos, qvel=arm.qvel, ctrl=arm.ctrl)

    def physics_model(self, scenario: Scenarios, mjx_model: mjx.Model | None = None) -> mjx.Model:
        """The MJX model of the arm's dynamics in ``scenario``'s episode: on the hydraulic
        machine, with its payload (``hydraulics.with_payload``); ``mjx_model`` replaces the
        scene's (a model with other fields, for gradients)."""
        model = self.scene.physics_mjx_model if mjx_model is None else mjx_model
        if not self.hydraulic:
            return model
        return hydraulics.with_payload(model, self.hydraulics, scenario.payload_kg)

    def physics_substep(self, model: mjx.Model, arm: ArmState, command: jax.Array) -> ArmState:
        """One physics step of the arm commanded at joint speeds ``command``
        (``motion.physics_substep``)."""
        return motion.physics_substep(self, model, arm, command)

    def hold_rollout(
        self, model: mjx.Model, arm: ArmState, actions: jax.Array, decisions: int
    ) -> tuple[jax.Array, ArmState]:
        """Hold each of ``actions`` for ``decisions`` decisions through the arm's dynamics
        (``motion.hold_rollout``): ``(B, decisions + 1, 3)`` joint angles, ``(B,)`` end states."""
        return motion.hold_rollout(self, model, arm, actions, decisions)

    def _tipping(self, model: mjx.Model, arm: ArmState, qacc) -> jax.Array:
        """The tipping margin at ``arm`` with accelerations ``qacc`` (at rest if None), metres
        (``motion.tipping_margin``); NaN on the servo machine."""
        if not self.hydraulic:
            return jnp.full((), jnp.nan, jnp.float32)
        qacc = jnp.zeros_like(arm.qvel) if qacc is None else qacc
        return motion.tipping_margin(self, model, arm, qacc)

    def time_s(self, state: State) -> jax.Array:
        """Seconds since the start of the episode."""
        return state.t.astype(jnp.float32) * self.config.decision_dt

    # -- pieces shared by reset, step, the mask and the lookahead ---------------------------

    def poses(self, scenario: Scenarios, time_s: jax.Array) -> collision.ScenePoses:
        """Object poses of ``scenario`` at ``time_s`` seconds."""
        return scene_poses(scenario, time_s, self.objects)

    def terrain_heights(self, scenario: Scenarios) -> jax.Array:
        """The episode's ``(rows, cols)`` terrain: the user DEM, or generated from its seed."""
        if self.dem is not None:
            return jnp.asarray(self.dem)
        return terrain.generate_heightfield(scenario.terrain_seed, self.config.terrain)

    def clearances(self, qpos, scenario, heights, time_s, flatness=None) -> jax.Array:
        """``(..., len(COLLIDERS))`` arm clearances over ``collision.COLLIDERS`` at ``qpos``
        (``flatness``: the state's, else computed from ``heights``)."""
        points = arm_points(qpos, self.arm)
        poses = self.poses(scenario, time_s)
        return collision.arm_clearances(
            points, poses, heights, self.arm, self.objects, self.config.terrain, flatness
        )

    def _observe(self, data: ArmState, scenario: Scenarios, time_s) -> jax.Array:
        poses = self.poses(scenario, time_s)
        bucket = arm_points(data.qpos, self.arm)[3]
        dump = poses.truck_centre + collision.rotate_z(
            jnp.asarray(self.objects.dump_centre), poses.truck_yaw
        )
        heading = scenario.rover_heading
        rover_vel = scenario.rover_speed * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        return jnp.concatenate(
            [
                data.qpos,
                data.qvel,
                poses.rock_centre - bucket,
                scenario.rock_radius[None],
                poses.rover_centre - bucket,
                rover_vel,
                dump - bucket,
            ]
        ).astype(jnp.float32)

    def _mask_poses(self, arm: ArmState, scenario) -> tuple[jax.Array, jax.Array]:
        """``(poses, within)``: each action's ``(A, P, 3)`` poses that the mask checks (the end of
        the next decision; on the hydraulic machine, and all the way until the arm could stop
        after it, ``motion.braking_poses``), and whether it stays within the joint ranges."""
        actions = jnp.arange(NUM_ACTIONS)
        q_next, within = hold_action(self, arm.qpos, actions, 1)  # (A, 3), (A,)
        if not self.hydraulic:
            return q_next[:, None], within
        path, ends = self.hold_rollout(self.physics_model(scenario), arm, actions, 1)
        return motion.braking_poses(self, path[:, 1], ends), within

    def _clearances_and_mask(self, qpos, times, arm, scenario, heights, flatness, t, checked):
        """``(clear, allowed)``: the ``(R, len(COLLIDERS))`` clearances at ``qpos`` ``(R, 3)``,
        ``times`` ``(R,)`` seconds, and the actions allowed at ``arm`` at decision ``t`` (keeping
        ``mask_margin`` from the ``checked`` colliders at its mask poses). Both from one call of
        the clearances, most of a step's program, so that it is compiled once, not twice."""
        poses, within = self._mask_poses(arm, scenario)
        time_next = (t + 1).astype(jnp.float32) * self.config.decision_dt
        rows = jnp.concatenate([qpos, poses.reshape(-1, 3)])
        at = jnp.concatenate([times, jnp.broadcast_to(time_next, (len(rows) - len(qpos),))])
        clear = self.clearances(rows, scenario, heights, at, flatness)
        ahead = clear[len(qpos) :].reshape(*poses.shape[:2], -1)
        return clear[: len(qpos)], allowed_actions(ahead, within, checked, self.config.mask_margin)

    # -- the environment API ----------------------------------------------------------------

    def reset(self, scenario: Scenarios, mask=None) -> State:
        """Start an episode of ``scenario`` (a single one; vmap for batches).

        Args:
          scenario: the episode's layout.
          mask: the episode's action-mask variant: a name of ``MASKS``, or a
            ``(len(COLLIDERS),)`` bool array of the colliders to check (traced: episodes of one
            batch may differ); ``EnvConfig.mask`` when None.
        """
        if not isinstance(scenario.rock_radius, jax.core.Tracer):
            validate_scenarios(jax.tree.map(lambda x: np.asarray(x)[None], scenario), "scenario")
        checked = mask
        if mask is None or isinstance(mask, str):
            checked = checked_colliders(self.config.mask if mask is None else mask)
        return self._reset_traced(jax.tree.map(jnp.asarray, scenario), jnp.asarray(checked, bool))

    def _reset(self, scenario: Scenarios, checked: jax.Array) -> State:
        heights = self.terrain_heights(scenario)
        flatness = terrain.flatness(heights, self.config.terrain)
        model = self.scene.physics_mjx_model  # at rest, the servos' targets zero
        still = lambda size: jnp.zeros((size,), jnp.float32)
        valve = still(model.nu) if self.hydraulic else None  # closed
        data = ArmState(
            scenario.start_qpos.astype(jnp.float32), still(model.nv), still(model.nu), valve
        )
        t = jnp.zeros((), jnp.int32)
        at_start = (data.qpos[None], jnp.zeros((1,), jnp.float32))
        clear, allowed = self._clearances_and_mask(
            *at_start, data, scenario, heights, flatness, t, checked
        )
        false = jnp.zeros((), bool)
        return State(
            data=data,
            obs=self._observe(data, scenario, 0.0),
            allowed=allowed,
            done=false,
            success=false,
            collided=false,
            collided_with=jnp.zeros((len(collision.COLLIDERS),), bool),
            timed_out=false,
            checked=checked,
            t=t,
            path_length=jnp.zeros((), jnp.float32),
            min_clearance=jnp.min(clear[0, :2]),
            tipping_margin=self._tipping(self.physics_model(scenario), data, None),
            scenario=scenario,
            heights=heights,
            flatness=flatness,
        )

    def _mocap_pos(self, scenario: Scenarios, time_s) -> jax.Array:
        """``(3, 3)`` the whole scene's mocap positions (truck, rock, rover) at ``time_s``, for
        drawing it; the arm's dynamics (``scene.physics_mjx_model``) has no mocap bodies."""
        poses = self.poses(scenario, time_s)
        rows = {
            self.scene.mocap_truck: poses.truck_centre,
            self.scene.mocap_rock: poses.rock_centre,
            self.scene.mocap_rover: poses.rover_centre,
        }
        return jnp.stack([rows[i] for i in range(3)])

    def _mocap_quat(self, scenario: Scenarios) -> jax.Array:
        def yaw_quat(yaw):
            return jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])

        rows = {
            self.scene.mocap_truck: yaw_quat(scenario.truck_yaw),
            self.scene.mocap_rock: yaw_quat(0.0 * scenario.truck_yaw),
            self.scene.mocap_rover: yaw_quat(scenario.rover_heading),
        }
        return jnp.stack([rows[i] for i in range(3)])

    def action_mask(self, state: State) -> jax.Array:
        """``(NUM_ACTIONS,)`` bool: actions allowed in ``state`` (no-op always)."""
        return state.allowed

    def step(self, state: State, action: jax.Array) -> State:
        """Hold ``action`` (an index into ``ACTIONS``) for one decision; a finished episode stays
        unchanged."""
        if not isinstance(action, jax.core.Tracer):
            a = np.asarray(action)
            if a.shape != () or not np.issubdtype(a.dtype, np.integer) or not 0 <= a < NUM_ACTIONS:
                raise InputError(
                    f"action: expected an integer in 0..{NUM_ACTIONS - 1}, got {action!r}"
                )
        return self._step_traced(state, jnp.asarray(action, jnp.int32))

    def _step(self, state: State, action: jax.Array) -> State:
        scenario, heights, flatness = state.scenario, state.heights, state.flatness
        model = self.physics_model(scenario)
        sub_dt = self.config.decision_dt / self.substeps
        t0 = state.t.astype(jnp.float32) * self.config.decision_dt
        command = self.velocities[action]
        arm = state.data
        bucket0 = arm_points(arm.qpos, self.arm)[3]

        def substep(c: _Substep, k):
            next_arm = self.physics_substep(model, c.arm, command)
            # The step's accelerations (an end stop's arrest included), at the state they act in.
            qacc = (next_arm.qvel - c.arm.qvel) / sub_dt
            tipping = jnp.minimum(c.tipping_margin, self._tipping(model, c.arm, qacc))
            bucket = arm_points(next_arm.qpos, self.arm)[3]
            poses = self.poses(scenario, t0 + (k + 1) * sub_dt)
            in_dump = collision.dump_sdf(bucket, poses, self.objects) < 0.0
            length = c.path_length + jnp.linalg.norm(bucket - c.bucket)
            return _Substep(next_arm, bucket, length, tipping), (next_arm.qpos, in_dump)

        init = _Substep(arm, bucket0, state.path_length, state.tipping_margin)
        ks = jnp.arange(self.substeps, dtype=jnp.float32)
        end, (path, in_dump) = jax.lax.scan(substep, init, ks)
        arm, length, t = end.arm, end.path_length, state.t + 1
        # The substeps' clearances, after the loop: with the next decision's mask in one call.
        clear, allowed = self._clearances_and_mask(
            path, t0 + (ks + 1) * sub_dt, arm, scenario, heights, flatness, t, state.checked
        )
        hit_so_far = state.collided_with | (jnp.cumsum(clear < 0.0, axis=0) > 0)  # (S, COLL)
        collided_with = hit_so_far[-1]
        min_clear = jnp.minimum(state.min_clearance, jnp.min(clear[:, :2]))
        # Arrival counts only if nothing was hit up to and including its substep.
        inside = jnp.any(in_dump & ~jnp.any(hit_so_far, axis=-1))
        collided = jnp.any(collided_with)
        success = inside & ~collided
        timed_out = ~success & ~collided & (t >= self.config.max_decisions)
        time_s = t.astype(jnp.float32) * self.config.decision_dt
        new = State(
            data=arm,
            obs=self._observe(arm, scenario, time_s),
            allowed=allowed,
            done=success | collided | timed_out,
            success=success,
            collided=collided,
            collided_with=collided_with,
            timed_out=timed_out,
            checked=state.checked,
            t=t,
            path_length=length,
            min_clearance=min_clear,
            tipping_margin=end.tipping_margin,
            scenario=scenario,
            heights=heights,
            flatness=flatness,
        )
        constant = dict(scenario=None, heights=None, flatness=None)
        frozen = jax.tree.map(
            lambda old, nw: jnp.where(state.done, old, nw),
            state.replace(**constant),
            new.replace(**constant),
        )
        return frozen.replace(scenario=scenario, heights=heights, flatness=flatness)


def make_env(
    config: EnvConfig = EnvConfig(), dem: np.ndarray | str | None = None, scene: Scene | None = None
) -> Env:
    """Build the environment.

    Args:
      config: static settings.
      dem: optional user terrain, an array or a ``.npy`` path of ``(rows, cols)`` heights in
        metres, used for every scenario instead of the generated terrain.
      scene: optionally a pre-built ``Scene`` (from ``scene.make_scene``).
    """
    if isinstance(dem, str):
        dem = terrain.load_dem(dem, config.terrain)
    return Env(scene or make_scene(dynamics=config.dynamics), config, dem)


@functools.lru_cache(maxsize=1)
def default_env() -> Env:
    """The environment with default settings, built once per process and shared."""
    return make_env()
