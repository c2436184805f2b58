"""Collisions as events: analytic signed distances between the arm and the scene.

On a CPU, MJX's contact solver is far too slow for lookahead (BRIEF §5), so the solver runs
contact-free and this module decides what touches what. The arm is a chain of spheres swept along
the boom and the stick plus the bucket sphere; the rock is a sphere, the rover and the truck's bed
and cab are yawed boxes, the dump area is a box above the truck's bed, the terrain is the
heightfield under each arm sphere, and the machine's own body (self-collision) is two boxes: the
tracks (fixed) and the cab's upper structure (it swings with the arm). Every function is pure,
batched by broadcasting over leading axes, and differentiable almost everywhere. Positive clearance means apart, negative penetration.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from excavator_jax.sim import terrain as terrain_lib
from excavator_jax.sim.scene import ArmGeometry

#: Things the arm can collide with, in the order of the ``collided_with`` flags. ``"body"`` is the
#: machine itself: its tracks and its cab (a bucket or boom driven into them is a collision).
COLLIDERS: tuple[str, ...] = ("rock", "rover", "truck", "terrain", "body")

#: Spheres swept along each arm link (the boom, the stick); the bucket is one more sphere.
BOOM_SPHERES = 9
STICK_SPHERES = 5

#: The body collider checks the tracks against the arm's spheres from the second on (the first
#: is the boom's foot pin, which sits in the cab), and the cab against the stick's and the
#: bucket's spheres (the boom is hinged to the cab: its second sphere stays within 0.16 m of the
#: cab's box at every pose, its third and later keep at least 0.66 m). Within the joint ranges
#: the tracks can be reached by the boom and the bucket (the boom below about 0.03 rad over
#: them), the cab by nothing: ``tests/test_collision.py`` checks both on a grid of the ranges.
BODY_TRACKS_FROM = 1
BODY_CAB_FROM = BOOM_SPHERES


@dataclasses.dataclass(frozen=True)
class ObjectGeometry:
    """Sizes of the scene objects, read from the MJCF asset (metres, truck/rover frames).

    Attributes:
      truck_boxes: ((centre_xyz, half_sizes_xyz), ...) of the truck's bed and cab, truck frame.
      dump_centre: centre of the dump-area box in the truck frame.
      dump_half: half sizes of the dump-area box.
      rover_half: half sizes of the rover's box; its centre sits ``rover_half[2]`` above ground.
      tracks_box: (centre_xyz, half_sizes_xyz) of the tracks (the undercarriage), world frame.
      cab_box: (centre_xyz, half_sizes_xyz) of the cab's upper structure in the cab frame, from
        the swing axis at ``ArmGeometry.cab_origin`` (it turns with the swing angle).
      rock_embed: the rock's centre height as a fraction of its radius (partly buried).
      machine_radius: radius of the excavator's footprint (undercarriage and swinging cab).
    """

    truck_boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]
    dump_centre: tuple[float, float, float]
    dump_half: tuple[float, float, float]
    rover_half: tuple[float, float, float]
    tracks_box: tuple[tuple[float, float, float], tuple[float, float, float]]
    cab_box: tuple[tuple[float, float, float], tuple[float, float, float]]
    rock_embed: float = 0.8
    machine_radius: float = 3.0


def object_geometry(model: mujoco.MjModel) -> ObjectGeometry:
    """Read the truck, dump-area, rover and machine-body sizes from the compiled model."""

    def box(name, offset=(0.0, 0.0, 0.0)):
        g = model.geom(name)
        centre = tuple(float(v + o) for v, o in zip(g.pos, offset))
        return centre, tuple(float(v) for v in g.size)

    dump = model.site("dump_area")
    return ObjectGeometry(
        truck_boxes=(box("truck_bed"), box("truck_cab")),
        dump_centre=tuple(float(v) for v in dump.pos),
        dump_half=tuple(float(v) for v in dump.size),
        rover_half=tuple(float(v) for v in model.geom("rover").size),
        tracks_box=box("tracks", model.body("undercarriage").pos),
        cab_box=box("cab_body"),
    )


class ScenePoses(NamedTuple):
    """Where the scene objects are at one instant (leading axes broadcast).

    Attributes:
      rock_centre: ``(..., 3)`` metres; rock_radius: ``(...)`` metres.
      rover_centre: ``(..., 3)`` metres; rover_yaw: ``(...)`` radians (its heading).
      truck_centre: ``(..., 3)`` metres (on the ground); truck_yaw: ``(...)`` radians.
    """

    rock_centre: jax.Array
    rock_radius: jax.Array
    rover_centre: jax.Array
    rover_yaw: jax.Array
    truck_centre: jax.Array
    truck_yaw: jax.Array


def rotate_z(v: jax.Array, yaw: jax.Array) -> jax.Array:
    """Rotate ``(..., 3)`` vectors by ``yaw`` radians about z (yaw broadcasts over leading axes)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x = c * v[..., 0] - s * v[..., 1]
    y = s * v[..., 0] + c * v[..., 1]
    z = jnp.broadcast_to(v[..., 2], x.shape)
    return jnp.stack([x, y, z], axis=-1)


def box_sdf(p: jax.Array, centre: jax.Array, yaw: jax.Array, half: jax.Array) -> jax.Array:
    """Signed distance from points to a box yawed about z.

    Args:
      p: ``(..., 3)`` points, world frame, metres.
      centre: ``(..., 3)`` box centre; ``yaw``: ``(...)`` radians; ``half``: ``(3,)`` half sizes.

    Returns:
      ``(...)`` signed distance, metres (negative inside).
    """
    local = rotate_z(p - centre, -yaw)
    q = jnp.abs(local) - half
    outside = jnp.sqrt(jnp.sum(jnp.square(jnp.maximum(q, 0.0)), axis=-1) + 1e-12)
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    return outside + inside


def segment_point_distance(a: jax.Array, b: jax.Array, p: jax.Array) -> jax.Array:
    """Distance from ``p`` to the segment ``a``–``b`` (all ``(..., 3)``), metres."""
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, -1) / (jnp.sum(ab * ab, -1) + 1e-9), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return jnp.sqrt(jnp.sum(jnp.square(p - closest), -1) + 1e-12)


def arm_spheres(points: jax.Array, arm: ArmGeometry) -> tuple[jax.Array, jax.Array]:
    """Spheres covering the arm: along the boom, along the stick, and the bucket.

    Args:
      points: ``(..., 4, 3)`` arm reference points from ``scene.arm_points``.
      arm: the arm's geometry (radii).

    Returns:
      centres ``(..., S, 3)`` and radii ``(S,)``, metres, with ``S = 9 + 5 + 1``.
    """
    boom_base, stick_base, stick_tip, bucket = (points[..., i, :] for i in range(4))
    tb = jnp.linspace(0.0, 1.0, BOOM_SPHERES)[:, None]
    ts = jnp.linspace(0.0, 1.0, STICK_SPHERES)[:, None]
    boom = boom_base[..., None, :] + tb * (stick_base - boom_base)[..., None, :]
    stick = stick_base[..., None, :] + ts * (stick_tip - stick_base)[..., None, :]
    centres = jnp.concatenate([boom, stick, bucket[..., None, :]], axis=-2)
    radii = jnp.concatenate(
        [
            jnp.full((BOOM_SPHERES,), arm.boom_radius),
            jnp.full((STICK_SPHERES,), arm.stick_radius),
            jnp.full((1,), arm.bucket_radius),
        ]
    )
    return centres, radii


def truck_box_poses(
    poses: ScenePoses, objects: ObjectGeometry
) -> list[tuple[jax.Array, jax.Array]]:
    """World centres ``(..., 3)`` and half sizes ``(3,)`` of the truck's collision boxes."""
    out = []
    for centre, half in objects.truck_boxes:
        offset = rotate_z(jnp.asarray(centre, jnp.float32), poses.truck_yaw)
        out.append((poses.truck_centre + offset, jnp.asarray(half, jnp.float32)))
    return out


def dump_sdf(p: jax.Array, poses: ScenePoses, objects: ObjectGeometry) -> jax.Array:
    """Signed distance from ``(..., 3)`` points to the dump-area box, metres (negative inside)."""
    centre = poses.truck_centre + rotate_z(jnp.asarray(objects.dump_centre), poses.truck_yaw)
    return box_sdf(p, centre, poses.truck_yaw, jnp.asarray(objects.dump_half))


def _sphere_offsets(arm: ArmGeometry) -> tuple[jax.Array, jax.Array]:
    """Interpolation weights ``(S, 4)`` of the arm's sphere centres over its 4 reference points,
    and the spheres' radii ``(S,)``: ``centres = weights @ points`` (see :func:`arm_spheres`)."""
    tb = np.linspace(0.0, 1.0, BOOM_SPHERES)
    ts = np.linspace(0.0, 1.0, STICK_SPHERES)
    w = np.zeros((BOOM_SPHERES + STICK_SPHERES + 1, 4), np.float32)
    w[:BOOM_SPHERES, 0], w[:BOOM_SPHERES, 1] = 1.0 - tb, tb
    w[BOOM_SPHERES:-1, 1], w[BOOM_SPHERES:-1, 2] = 1.0 - ts, ts
    w[-1, 3] = 1.0
    radii = np.concatenate(
        [
            np.full(BOOM_SPHERES, arm.boom_radius),
            np.full(STICK_SPHERES, arm.stick_radius),
            [arm.bucket_radius],
        ]
    )
    return jnp.asarray(w), jnp.asarray(radii, jnp.float32)


# The box, terrain and body checks keep the x, y and z of points and spheres as separate arrays
# (``(..., K)`` each) rather than one ``(..., K, 3)``: a last axis of 3 defeats the CPU compiler's
# vectorisation (experiments/profile_expert.py measures both layouts on the planner's poses).


def _in_frame(points: jax.Array, centre: jax.Array, cos: jax.Array, sin: jax.Array):
    """The x, y, z, each ``(..., K)``, of ``(..., K, 3)`` points in the frame at ``centre``
    ``(..., 3)`` turned about z by the angle whose cosine and sine are ``cos``, ``sin``."""
    d = points - centre[..., None, :]
    return (*_turn(d[..., 0], d[..., 1], cos[..., None], sin[..., None]), d[..., 2])


def _turn(x, y, c, s):
    """``x, y`` seen from a frame turned about z by the angle of cosine ``c`` and sine ``s``."""
    return c * x + s * y, c * y - s * x


def _sphere_coordinates(weights: jax.Array, *coordinates: jax.Array) -> list[jax.Array]:
    """Each coordinate ``(..., 4)`` of the arm's reference points at its spheres, ``(..., S)``."""
    return [jnp.einsum("sk,...k->...s", weights, v) for v in coordinates]


def _spheres_box_clearance(x, y, z, radii, half) -> jax.Array:
    """Smallest signed clearance, ``(...)``, of spheres at ``x, y, z`` (``(..., S)`` each, in the
    frame of an axis-aligned box centred at the origin) with ``radii`` ``(S,)`` from the box of
    half sizes ``half``."""
    qx, qy, qz = (jnp.abs(v) - float(h) for v, h in zip((x, y, z), half))
    outside = jnp.sqrt(
        jnp.square(jnp.maximum(qx, 0.0))
        + jnp.square(jnp.maximum(qy, 0.0))
        + jnp.square(jnp.maximum(qz, 0.0))
        + 1e-12
    )
    inside = jnp.minimum(jnp.maximum(jnp.maximum(qx, qy), qz), 0.0)
    return jnp.min(outside + inside - radii, axis=-1)


def box_clearance(
    points: jax.Array, arm: ArmGeometry, centre: jax.Array, yaw: jax.Array, half
) -> jax.Array:
    """Smallest signed clearance of the arm's spheres from a box yawed about z, ``(...)`` metres.

    The 4 reference points are moved into the box's frame first and the sphere centres
    interpolated there (a rigid motion commutes with the interpolation).

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      arm: the arm's geometry (radii).
      centre: ``(..., 3)`` box centre; ``yaw``: ``(...)`` radians; ``half``: ``(3,)`` half sizes.
    """
    weights, radii = _sphere_offsets(arm)
    local = _in_frame(points, centre, jnp.cos(yaw), jnp.sin(yaw))
    return _spheres_box_clearance(*_sphere_coordinates(weights, *local), radii, half)


def rock_clearance(points: jax.Array, poses: ScenePoses, arm: ArmGeometry) -> jax.Array:
    """Signed clearance of the arm (boom and stick capsules, bucket sphere) from the rock."""
    boom_base, stick_base, stick_tip, bucket = (points[..., i, :] for i in range(4))
    rc = poses.rock_centre
    return (
        jnp.minimum(
            jnp.minimum(
                segment_point_distance(boom_base, stick_base, rc) - arm.boom_radius,
                segment_point_distance(stick_base, stick_tip, rc) - arm.stick_radius,
            ),
            jnp.sqrt(jnp.sum(jnp.square(bucket - rc), -1) + 1e-12) - arm.bucket_radius,
        )
        - poses.rock_radius
    )


def rover_clearance(
    points: jax.Array, poses: ScenePoses, arm: ArmGeometry, objects: ObjectGeometry
) -> jax.Array:
    """Signed clearance of the arm's spheres from the rover's box."""
    return box_clearance(points, arm, poses.rover_centre, poses.rover_yaw, objects.rover_half)


def truck_clearance(
    points: jax.Array, poses: ScenePoses, arm: ArmGeometry, objects: ObjectGeometry
) -> jax.Array:
    """Signed clearance of the arm's spheres from the truck's bed and cab.

    Both boxes are checked in the truck's frame (one rotation of the 4 reference points).
    """
    weights, radii = _sphere_offsets(arm)
    yaw = poses.truck_yaw
    x, y, z = _in_frame(points, poses.truck_centre, jnp.cos(yaw), jnp.sin(yaw))
    clearances = []
    for (cx, cy, cz), half in objects.truck_boxes:
        spheres = _sphere_coordinates(weights, x - cx, y - cy, z - cz)
        clearances.append(_spheres_box_clearance(*spheres, radii, half))
    return functools.reduce(jnp.minimum, clearances)


def object_clearances(
    points: jax.Array,
    poses: ScenePoses,
    arm: ArmGeometry,
    objects: ObjectGeometry,
    spheres: tuple[jax.Array, jax.Array] | None = None,
) -> jax.Array:
    """Signed clearance of the whole arm from the rock, the rover and the truck.

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      poses: object poses, leading axes broadcastable with ``points``' leading axes.
      arm, objects: geometry.
      spheres: unused (the boxes interpolate the spheres in their own frames); kept so that
        callers that computed ``arm_spheres`` keep working.

    Returns:
      ``(..., 3)`` clearance in metres (rock, rover, truck); negative means penetration.
    """
    del spheres
    return jnp.stack(
        [
            rock_clearance(points, poses, arm),
            rover_clearance(points, poses, arm, objects),
            truck_clearance(points, poses, arm, objects),
        ],
        axis=-1,
    )


def _spheres_of(points, arm, spheres) -> tuple[list[jax.Array], jax.Array]:
    """The spheres' x, y, z (``(..., S)`` each) and radii, from ``spheres`` (``arm_spheres``'
    output) where the caller has them, else from the 4 reference points."""
    if spheres is not None:
        centres, radii = spheres
        return [centres[..., i] for i in range(3)], radii
    weights, radii = _sphere_offsets(arm)
    return _sphere_coordinates(weights, *(points[..., i] for i in range(3))), radii


def terrain_clearance(
    points: jax.Array,
    heights: jax.Array,
    arm: ArmGeometry,
    terrain_config: terrain_lib.TerrainConfig = terrain_lib.TerrainConfig(),
    spheres: tuple[jax.Array, jax.Array] | None = None,
) -> jax.Array:
    """Lowest gap between the arm's spheres and the heightfield under them, ``(...)`` metres."""
    (x, y, z), radii = _spheres_of(points, arm, spheres)
    return _terrain_gap(x, y, z, radii, heights, terrain_config)


def _terrain_gap(x, y, z, radii, heights, terrain_config) -> jax.Array:
    ground = terrain_lib.height_at_xy(heights, x, y, terrain_config)
    return jnp.min(z - radii - ground, -1)


def body_clearance(
    points: jax.Array,
    arm: ArmGeometry,
    objects: ObjectGeometry,
    spheres: tuple[jax.Array, jax.Array] | None = None,
) -> jax.Array:
    """Signed clearance of the arm from the machine's own tracks and cab (self-collision).

    The arm's spheres from :data:`BODY_TRACKS_FROM` on are checked against the tracks' box (fixed
    in the world), those from :data:`BODY_CAB_FROM` on (stick and bucket) against the cab's box
    (turned by the swing angle, read off the boom pivot's position).

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      arm, objects: geometry.
      spheres: ``arm_spheres(points, arm)`` when the caller already has them.

    Returns:
      ``(...)`` clearance in metres; negative means penetration.
    """
    (x, y, z), radii = _spheres_of(points, arm, spheres)
    return _body_gap(points, x, y, z, radii, arm, objects)


def _body_gap(points, x, y, z, radii, arm: ArmGeometry, objects: ObjectGeometry) -> jax.Array:
    (tx, ty, tz), half = objects.tracks_box
    n = BODY_TRACKS_FROM
    tracks = _spheres_box_clearance(
        x[..., n:] - tx, y[..., n:] - ty, z[..., n:] - tz, radii[n:], half
    )
    # The swing angle from the boom pivot's bearing about the swing axis (the pivot sits at the
    # fixed bearing ``atan2(boom_offset)`` in the cab's frame): its cosine and sine directly.
    ox, oy, oz = arm.cab_origin
    fx, fy = points[..., 0, 0] - ox, points[..., 0, 1] - oy
    norm = jnp.sqrt(fx * fx + fy * fy)
    bearing = math.atan2(arm.boom_offset[1], arm.boom_offset[0])
    cb, sb = math.cos(bearing), math.sin(bearing)
    c = (fx * cb + fy * sb) / norm
    s = (fy * cb - fx * sb) / norm
    n = BODY_CAB_FROM
    lx, ly = _turn(x[..., n:] - ox, y[..., n:] - oy, c[..., None], s[..., None])
    (cx, cy, cz), half = objects.cab_box
    cab = _spheres_box_clearance(lx - cx, ly - cy, z[..., n:] - oz - cz, radii[n:], half)
    return jnp.minimum(tracks, cab)


def arm_clearances(
    points: jax.Array,
    poses: ScenePoses,
    heights: jax.Array,
    arm: ArmGeometry,
    objects: ObjectGeometry,
    terrain_config: terrain_lib.TerrainConfig = terrain_lib.TerrainConfig(),
) -> jax.Array:
    """Signed clearance of the whole arm from each of ``COLLIDERS``, ``(..., 5)`` metres.

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      poses: object poses, leading axes broadcastable with ``points``' leading axes.
      heights: ``(rows, cols)`` terrain heights, metres.
      arm, objects, terrain_config: geometry.
    """
    (x, y, z), radii = _spheres_of(points, arm, None)
    objs = object_clearances(points, poses, arm, objects)
    ground = _terrain_gap(x, y, z, radii, heights, terrain_config)
    body = _body_gap(points, x, y, z, radii, arm, objects)
    return jnp.concatenate([objs, ground[..., None], body[..., None]], axis=-1)
