"""Episode layouts drawn by Latin Hypercube Sampling, with the paper's constraints.

A scenario fixes everything an episode starts from: where the truck (and so the dump area) is,
the rock's position and size, the rover's start, heading and speed, the arm's start pose and the
terrain seed. ``sample_scenarios`` draws them with ``scipy.stats.qmc.LatinHypercube`` on the host
and keeps only layouts that satisfy the constraints, re-drawing until exactly ``n`` are valid:

* the rover starts at least ``rover_min_distance`` from the rock, the truck and the machine;
* its straight path over the whole episode keeps ``rover_path_clearance`` from them; the path is
  laid by its closest approach to the swing axis (``rover_offset``, at a time drawn from
  ``rover_closest_time``), so that the rover always crosses the arm's workspace;
* the dump area lies within the arm's reach;
* the start pose is collision-free (``start_clearance`` from every collider) and not already in
  the dump area.
"""

from __future__ import annotations

import dataclasses
import os
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from scipy.stats import qmc

from excavator_jax.core import fileio
from excavator_jax.core.errors import InputError
from excavator_jax.core.host import entry_point
from excavator_jax.sim import collision, terrain
from excavator_jax.sim.config import EnvConfig
from excavator_jax.sim.hydraulics import DEFAULT_PAYLOAD_KG, PAYLOAD_RANGE_KG
from excavator_jax.sim.scene import ArmGeometry, arm_points, arm_points_on_host, make_scene


@struct.dataclass
class Scenarios:
    """Scene parameters of a batch of episodes (leading axis ``n``; a single one has none).

    Attributes:
      truck_xy: ``(n, 2)`` truck centre on the ground, metres.
      truck_yaw: ``(n,)`` truck heading, radians in [-π, π].
      rock_xy: ``(n, 2)`` rock centre on the ground, metres.
      rock_radius: ``(n,)`` metres.
      rover_xy: ``(n, 2)`` rover start, metres.
      rover_heading: ``(n,)`` radians in [-π, π].
      rover_speed: ``(n,)`` metres per second.
      start_qpos: ``(n, 3)`` start angles of swing, boom and stick, radians.
      terrain_seed: ``(n,)`` int32 seed of the generated terrain.
      payload_kg: ``(n,)`` kilograms of regolith in the bucket (``hydraulics.PAYLOAD_RANGE_KG``;
        the hydraulic machine carries it, the servo machine's arm is gravity compensated and
        does not feel it). Drawn from a stream of its own, so every other field is what it was
        before the field existed; files without it read ``hydraulics.DEFAULT_PAYLOAD_KG``.
    """

    truck_xy: jax.Array
    truck_yaw: jax.Array
    rock_xy: jax.Array
    rock_radius: jax.Array
    rover_xy: jax.Array
    rover_heading: jax.Array
    rover_speed: jax.Array
    start_qpos: jax.Array
    terrain_seed: jax.Array
    payload_kg: jax.Array

    def __len__(self) -> int:
        return int(np.shape(self.rock_radius)[0])

    def __getitem__(self, index) -> Scenarios:
        return jax.tree.map(lambda x: x[index], self)


#: Version of the ``.npz`` scenario format written by ``save_scenarios``.
FORMAT_VERSION = 1

#: Field name -> (shape after the batch axis, lower bound, upper bound). Bounds are inclusive.
FIELDS: dict[str, tuple[tuple[int, ...], float, float]] = {
    "truck_xy": ((2,), -14.0, 14.0),
    "truck_yaw": ((), -np.pi, np.pi),
    "rock_xy": ((2,), -14.0, 14.0),
    "rock_radius": ((), 0.3, 3.0),
    "rover_xy": ((2,), -40.0, 40.0),
    "rover_heading": ((), -np.pi, np.pi),
    "rover_speed": ((), 0.0, 3.0),
    "start_qpos": ((3,), -np.pi, np.pi),
    "terrain_seed": ((), 0, 2**31 - 1),
    "payload_kg": ((), 0.0, 10000.0),
}

#: Fields that a scenario file may lack, and the value each then reads.
FIELD_DEFAULTS: dict[str, float] = {"payload_kg": DEFAULT_PAYLOAD_KG}

#: Entropy of the payload's stream, mixed with the seed: the payloads of ``sample_scenarios(n,
#: seed)`` are ``default_rng([seed, PAYLOAD_STREAM]).uniform(*PAYLOAD_RANGE_KG, n)``.
PAYLOAD_STREAM = 45


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """Ranges of the LHS dimensions and the constraints' margins (metres, radians, seconds).

    The truck is placed by its dump area: at azimuth ``start swing ± swing_angle`` from the
    machine and radius ``dump_radius``, its long axis near the tangent (``truck_yaw_jitter``).
    The rock lies on the swing arc between the start and the dump area, at fraction
    ``rock_arc_fraction`` of the way, radius ``rock_radial`` from the swing axis. The rover's
    straight path passes ``rover_offset`` from the swing axis at ``rover_closest_time`` (a
    fraction of the episode's duration, ``EnvConfig.episode_seconds``).
    """

    swing_angle: tuple[float, float] = (1.2, 2.4)
    dump_radius: tuple[float, float] = (5.5, 7.8)
    truck_yaw_jitter: tuple[float, float] = (-0.5, 0.5)
    rock_arc_fraction: tuple[float, float] = (0.3, 0.7)
    rock_radial: tuple[float, float] = (4.5, 8.5)
    rock_radius: tuple[float, float] = (0.8, 1.5)
    rover_offset: tuple[float, float] = (4.8, 9.0)
    rover_closest_time: tuple[float, float] = (0.15, 0.85)
    rover_speed: tuple[float, float] = (0.2, 1.0)
    start_swing: tuple[float, float] = (-0.4, 0.4)
    start_boom: tuple[float, float] = (0.0, 0.6)
    start_stick: tuple[float, float] = (-1.6, -0.7)
    rover_min_distance: float = 3.0
    rover_path_clearance: float = 0.5
    start_clearance: float = 0.3
    start_dump_distance: float = 1.5


#: Number of LHS dimensions (see ``_lhs_to_scenarios``).
_DIMS = 15


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _lhs_to_scenarios(
    u: np.ndarray, config: ScenarioConfig, dump_offset: np.ndarray, episode_seconds: float
) -> Scenarios:
    """Map ``(m, _DIMS)`` unit-cube samples to scene parameters."""

    def span(col, bounds):
        lo, hi = bounds
        return lo + (hi - lo) * u[:, col]

    swing0 = span(11, config.start_swing)
    side = np.where(u[:, 1] < 0.5, 1.0, -1.0)
    dump_az = swing0 + side * span(0, config.swing_angle)
    rho = span(2, config.dump_radius)
    dump_xy = np.stack([rho * np.cos(dump_az), rho * np.sin(dump_az)], -1)
    yaw = _wrap(dump_az + np.pi / 2 + span(3, config.truck_yaw_jitter))
    c, s = np.cos(yaw), np.sin(yaw)
    truck_xy = dump_xy - np.stack(
        [c * dump_offset[0] - s * dump_offset[1], s * dump_offset[0] + c * dump_offset[1]], -1
    )
    rock_az = swing0 + (dump_az - swing0) * span(4, config.rock_arc_fraction)
    rock_rho = span(5, config.rock_radial)
    rock_xy = np.stack([rock_rho * np.cos(rock_az), rock_rho * np.sin(rock_az)], -1)
    # The rover's path is laid by its closest approach to the swing axis, so that it always
    # crosses the workspace: offset, time of closest approach, heading and speed.
    heading = _wrap(span(9, (-np.pi, np.pi)))
    speed = span(10, config.rover_speed)
    offset = span(7, config.rover_offset)
    t_close = episode_seconds * span(8, config.rover_closest_time)
    direction = np.stack([np.cos(heading), np.sin(heading)], -1)
    normal = np.stack([-np.sin(heading), np.cos(heading)], -1)
    rover_xy = offset[:, None] * normal - (speed * t_close)[:, None] * direction
    start = np.stack([swing0, span(12, config.start_boom), span(13, config.start_stick)], -1)
    seeds = np.floor(u[:, 14] * (2**31 - 1)).astype(np.int32)
    f32 = partial(np.asarray, dtype=np.float32)
    return Scenarios(
        truck_xy=f32(truck_xy),
        truck_yaw=f32(yaw),
        rock_xy=f32(rock_xy),
        rock_radius=f32(span(6, config.rock_radius)),
        rover_xy=f32(rover_xy),
        rover_heading=f32(heading),
        rover_speed=f32(speed),
        start_qpos=f32(start),
        terrain_seed=seeds,
        payload_kg=np.full(len(seeds), DEFAULT_PAYLOAD_KG, np.float32),  # sample_scenarios draws it
    )


@entry_point("objects")
def scene_poses(
    scenario: Scenarios, time_s: jax.Array, objects: collision.ObjectGeometry
) -> collision.ScenePoses:
    """Object poses of a scenario at ``time_s`` seconds (the rover moves in a straight line).

    The leading shape of the result is the broadcast of the scenario's batch shape and
    ``time_s``'s shape (so a ``(H, 1)`` array of times gives poses for H instants).
    """
    time_s = jnp.asarray(time_s, jnp.float32)
    lead = jnp.broadcast_shapes(jnp.shape(scenario.rock_radius), time_s.shape)

    def b(x, tail=()):
        return jnp.broadcast_to(x, lead + tail)

    heading = scenario.rover_heading
    direction = jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    rover_xy = scenario.rover_xy + (scenario.rover_speed * time_s)[..., None] * direction
    radius = b(scenario.rock_radius)
    rock_z = objects.rock_embed * radius
    rover_z = jnp.full(lead, objects.rover_half[2], jnp.float32)
    return collision.ScenePoses(
        rock_centre=jnp.concatenate([b(scenario.rock_xy, (2,)), rock_z[..., None]], -1),
        rock_radius=radius,
        rover_centre=jnp.concatenate([b(rover_xy, (2,)), rover_z[..., None]], -1),
        rover_yaw=b(heading),
        truck_centre=jnp.concatenate([b(scenario.truck_xy, (2,)), jnp.zeros(lead + (1,))], -1),
        truck_yaw=b(scenario.truck_yaw),
    )


def _reach_table(arm: ArmGeometry, samples: int = 61) -> np.ndarray:
    """(radial, height) of the bucket centre over a grid of boom and stick angles."""
    boom = np.linspace(arm.joint_lower[1], arm.joint_upper[1], samples)
    stick = np.linspace(arm.joint_lower[2], arm.joint_upper[2], samples)
    b, s = np.meshgrid(boom, stick)
    q = np.stack([np.zeros_like(b), b, s], -1).reshape(-1, 3)
    pts = arm_points_on_host(q, arm)[:, 3]
    return np.stack([pts[:, 0], pts[:, 2]], -1)


def _path_clearance_to_disc(start, velocity, duration, centre, radius):
    """Minimum distance over the straight path from a disc (both ``(m, 2)``), metres."""
    a = start
    b = start + velocity * duration
    ab = b - a
    t = np.clip(np.sum((centre - a) * ab, -1) / (np.sum(ab * ab, -1) + 1e-9), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.linalg.norm(centre - closest, axis=-1) - radius


#: Layouts per call of the start-pose check: every set size runs the one compiled program.
CHECK_BLOCK = 256


def _violations(
    sc: Scenarios,
    arm: ArmGeometry,
    objects: collision.ObjectGeometry,
    config: ScenarioConfig,
    reach: np.ndarray,
    start_clearance_fn,
    episode_seconds: float,
) -> np.ndarray:
    """Boolean ``(m,)``: True where a drawn scenario breaks a constraint."""
    rover_r = float(np.hypot(objects.rover_half[0], objects.rover_half[1]))
    vel = sc.rover_speed[:, None] * np.stack(
        [np.cos(sc.rover_heading), np.sin(sc.rover_heading)], -1
    )
    truck_r = [
        (
            sc.truck_xy
            + np.stack(
                [
                    np.cos(sc.truck_yaw) * c[0] - np.sin(sc.truck_yaw) * c[1],
                    np.sin(sc.truck_yaw) * c[0] + np.cos(sc.truck_yaw) * c[1],
                ],
                -1,
            ),
            float(np.hypot(h[0], h[1])),
        )
        for c, h in objects.truck_boxes
    ]
    others = [(sc.rock_xy, sc.rock_radius), (np.zeros_like(sc.rock_xy), objects.machine_radius)]
    others += truck_r
    bad = np.zeros(len(sc), bool)
    for centre, radius in others:
        start_gap = np.linalg.norm(sc.rover_xy - centre, axis=-1) - radius - rover_r
        path_gap = _path_clearance_to_disc(
            sc.rover_xy, vel, episode_seconds, centre, radius + rover_r
        )
        bad |= start_gap < config.rover_min_distance
        bad |= path_gap < config.rover_path_clearance

    # Reach: some boom/stick pose puts the bucket centre inside the dump area's radial/height band.
    dump_c = sc.truck_xy + np.stack(
        [
            np.cos(sc.truck_yaw) * objects.dump_centre[0]
            - np.sin(sc.truck_yaw) * objects.dump_centre[1],
            np.sin(sc.truck_yaw) * objects.dump_centre[0]
            + np.cos(sc.truck_yaw) * objects.dump_centre[1],
        ],
        -1,
    )
    rho = np.linalg.norm(dump_c, axis=-1)
    margin = 0.5 * min(objects.dump_half[0], objects.dump_half[1])
    dr = np.abs(reach[None, :, 0] - rho[:, None]) < margin
    dz = np.abs(reach[None, :, 1] - objects.dump_centre[2]) < 0.8 * objects.dump_half[2]
    bad |= ~np.any(dr & dz, axis=-1)

    # The start-pose check generates each terrain: run it only on layouts that passed so far, in
    # blocks of CHECK_BLOCK (the last one padded), so that it compiles once for every set size.
    idx = np.flatnonzero(~bad)
    if idx.size:
        padded = np.resize(idx, int(np.ceil(idx.size / CHECK_BLOCK) * CHECK_BLOCK))
        blocks = [
            start_clearance_fn(sc[padded[i : i + CHECK_BLOCK]])
            for i in range(0, padded.size, CHECK_BLOCK)
        ]
        clear = np.concatenate([np.asarray(c) for c, _ in blocks])[: idx.size]
        dump_gap = np.concatenate([np.asarray(d) for _, d in blocks])[: idx.size]
        bad[idx] |= np.min(clear, -1) < config.start_clearance
        bad[idx] |= dump_gap < config.start_dump_distance
    return bad


def _make_start_check(arm, objects, terrain_config):
    @jax.jit
    def check(sc: Scenarios):
        def one(s):
            poses = scene_poses(s, 0.0, objects)
            pts = arm_points(s.start_qpos, arm)
            # The terrain's height evaluated exactly under the spheres covering the arm (no
            # grid): the margin covers the grid's interpolation and the slope under them.
            (x, y, z), radii = collision.covering_spheres(pts, arm)
            objs = collision.object_clearances(pts, poses, arm, objects)
            ground = terrain.terrain_height(s.terrain_seed, x, y, terrain_config)
            body = collision.body_clearance(pts, arm, objects)
            clear = jnp.concatenate([objs, jnp.min(z - radii - ground)[None], body[None]])
            return clear, collision.dump_sdf(pts[3], poses, objects)

        return jax.lax.map(one, sc, batch_size=CHECK_BLOCK)

    return check


_CHECKS: dict = {}


def sample_scenarios(
    n: int,
    seed: int,
    config: ScenarioConfig = ScenarioConfig(),
    env_config: EnvConfig = EnvConfig(),
) -> Scenarios:
    """Draw exactly ``n`` valid scenarios by LHS with rejection and re-drawing.

    Args:
      n: number of scenarios, ≥ 1.
      seed: seed of the LHS draws; the same seed gives identical scenarios.
      config: LHS ranges and constraint margins.
      env_config: the environment's settings: the episode's duration (the rover's path) and the
        terrain grid (the start pose's terrain clearance).

    Returns:
      ``Scenarios`` with leading axis ``n`` (numpy arrays).
    """
    if int(n) != n or n < 1:
        raise InputError(f"n: expected a positive integer number of scenarios, got {n!r}")
    n = int(n)
    scene = make_scene()
    arm = scene.geometry
    objects = collision.object_geometry(scene.mj_model)
    terrain_config = env_config.terrain
    key = (arm, objects, terrain_config)
    if key not in _CHECKS:
        _CHECKS[key] = _make_start_check(arm, objects, terrain_config)
    check = _CHECKS[key]
    reach = _reach_table(arm)
    dump_offset = np.asarray(objects.dump_centre[:2])
    rng = np.random.default_rng(seed)
    kept: list[Scenarios] = []
    have = 0
    batch = max(64, int(n * 2.5))
    while have < n:
        sampler = qmc.LatinHypercube(d=_DIMS, seed=rng)
        seconds = env_config.episode_seconds
        drawn = _lhs_to_scenarios(sampler.random(batch), config, dump_offset, seconds)
        bad = _violations(drawn, arm, objects, config, reach, check, seconds)
        good = drawn[np.flatnonzero(~bad)]
        kept.append(good)
        have += len(good)
    out = jax.tree.map(lambda *xs: np.concatenate(xs)[:n], *kept)
    payload = np.random.default_rng([seed, PAYLOAD_STREAM]).uniform(*PAYLOAD_RANGE_KG, n)
    return out.replace(payload_kg=payload.astype(np.float32))


def paper_split(seed: int = 0) -> tuple[Scenarios, Scenarios]:
    """The paper's protocol: 70 LHS episodes, the first 40 for training and the last 30 for evaluation."""
    scenarios = sample_scenarios(70, seed)
    return scenarios[:40], scenarios[40:]


def validate_scenarios(scenarios: Scenarios | dict, name: str = "scenarios") -> Scenarios:
    """Check shapes, dtypes, finiteness and bounds of every field; return numpy ``Scenarios``.

    Raises:
      InputError: naming the field (and the first offending episode) that is wrong.
    """
    fields = dataclasses.asdict(scenarios) if isinstance(scenarios, Scenarios) else dict(scenarios)
    if fields and all(f in fields for f in FIELDS if f not in FIELD_DEFAULTS):
        count = np.shape(fields["rock_radius"])[:1]
        for field, value in FIELD_DEFAULTS.items():
            fields.setdefault(field, np.full(count, value, np.float32))
    missing = [f for f in FIELDS if f not in fields]
    if missing:
        raise InputError(f"{name}: missing field(s) {', '.join(missing)}")
    extra = [f for f in fields if f not in FIELDS]
    if extra:
        raise InputError(f"{name}: unknown field(s) {', '.join(extra)}")
    out = {}
    count = None
    for field, (shape, lo, hi) in FIELDS.items():
        value = np.asarray(fields[field])
        if value.dtype.kind not in "iuf":  # integers or floats: no bool, complex, timedelta
            raise InputError(f"{name}.{field}: expected real numbers, got dtype {value.dtype}")
        if value.ndim != 1 + len(shape) or value.shape[1:] != shape:
            raise InputError(
                f"{name}.{field}: expected shape (n, {', '.join(map(str, shape))})".replace(
                    ", )", ")"
                )
                + f", got {value.shape}"
            )
        if count is None:
            count = value.shape[0]
        elif value.shape[0] != count:
            raise InputError(
                f"{name}.{field}: has {value.shape[0]} episodes, other fields have {count}"
            )
        if not np.all(np.isfinite(value)):
            episode = int(np.argwhere(~np.isfinite(value.reshape(count, -1)))[0, 0])
            raise InputError(f"{name}.{field}: NaN or inf in episode {episode}")
        outside = (value < lo) | (value > hi)
        if np.any(outside):
            episode = int(np.argwhere(outside.reshape(count, -1))[0, 0])
            raise InputError(
                f"{name}.{field}: value {value.reshape(count, -1)[episode].tolist()} in episode "
                f"{episode} outside the bounds [{lo:.6g}, {hi:.6g}]"
            )
        if field == "terrain_seed":
            if not np.all(value == np.round(value)):
                raise InputError(f"{name}.terrain_seed: expected integers")
            out[field] = value.astype(np.int32)
        else:
            out[field] = value.astype(np.float32)
    if count == 0:
        raise InputError(f"{name}: holds no episodes")
    return Scenarios(**out)


def save_scenarios(path: str, scenarios: Scenarios) -> None:
    """Write scenarios to ``path`` (``.npz``) atomically: a temporary file, then a rename."""
    scenarios = validate_scenarios(scenarios)
    with fileio.atomic_open(path) as f:
        np.savez(f, format_version=np.int32(FORMAT_VERSION), **dataclasses.asdict(scenarios))


def load_scenarios(path: str) -> Scenarios:
    """Read and validate scenarios saved by ``save_scenarios``.

    Raises:
      InputError: when the file is missing, unreadable, or any field is invalid.
    """
    fields = fileio.read_npz(path, "scenarios")
    version = fields.pop("format_version", None)
    if version is None:
        raise InputError(f"scenarios: {path!r} has no format_version (not a scenario file?)")
    if version.shape != () or version.dtype.kind not in "iu" or int(version) != FORMAT_VERSION:
        shown = version.tolist() if version.size < 8 else f"of shape {version.shape}"
        raise InputError(
            f"scenarios: {path!r} has format_version {shown!r}, expected {FORMAT_VERSION}"
        )
    return validate_scenarios(fields, name=os.path.basename(path))
