"""Collisions as events: signed distances between the arm the MJCF draws and the scene.

On a CPU, MJX's contact solver is far too slow for lookahead (BRIEF §5), so the solver runs
contact-free and this module decides what touches what, on the MJCF's own shapes: the boom and
the stick are capsules and the bucket a sphere (:data:`ARM_PARTS`); the rock is a sphere, the
rover and the truck's bed and cab are yawed boxes, the dump area is a box above the truck's bed,
the machine's own body (self-collision) is two boxes, the tracks (fixed) and the cab's upper
structure (it swings with the arm), and the terrain is MuJoCo's heightfield: the grid's triangles
(``terrain``).

What is exact and what is a bound (``tests/test_geometry_vs_mujoco.py`` checks both against
``mujoco.mj_geomDistance``):

* the rock, the rover, the truck and the body: exact, to float32 rounding. A capsule's clearance
  from a sphere is its axis's distance to the centre less both radii; from a box it is the
  smallest signed distance along its axis less its radius, in closed form
  (:func:`segment_box_sdf`). Where the axis itself enters a box the value is the axis's deepest
  point's (MuJoCo's penetration depth is at least that; events and masks only read signs and
  positive clearances).
* the terrain: a lower bound, never above the true clearance, and near the ground within
  :data:`TERRAIN_TOLERANCE` of it on the generated terrains (within a few millimetres over
  planar ground). The capsules are covered by spheres along their axes
  (:func:`covering_spheres`, at most :func:`covering_slack` below), and each sphere's distance to
  the surface is bounded from the vertical gap under its centre and the steepest slope near it
  (``terrain.ground_distance``: exact over a plane, below the true distance where the ground
  curves).

The boxes are checked together (``sim.boxes``): every capsule-box pair of the colliders asked for
goes through one stacked call of :func:`distance.segment_box_sdf`, every bucket-box pair through
one of :func:`distance.point_box_sdf` (:func:`box_clearances`).

Every function is pure, batched by broadcasting over leading axes, and differentiable almost
everywhere. Positive clearance means apart, negative penetration. The clearances are jitted, the
geometry static: from the host, one program per shape of the points.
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

from excavator_jax.core.host import entry_point
from excavator_jax.sim import distance
from excavator_jax.sim import terrain as terrain_lib
from excavator_jax.sim.boxes import (
    ARM_PARTS,
    BoxCheck,
    box_checks_clearance,
    in_frame,
    points_of,
    turn,
)
from excavator_jax.sim.scene import ArmGeometry

#: Things the arm can collide with, in the order of the ``collided_with`` flags. ``"body"`` is the
#: machine itself: its tracks and its cab (a bucket or boom driven into them is a collision).
COLLIDERS: tuple[str, ...] = ("rock", "rover", "truck", "terrain", "body")


#: Intervals of the boom's and the stick's axes between the terrain check's covering spheres
#: (:func:`covering_spheres`).
BOOM_SAMPLES = 20
STICK_SAMPLES = 12

#: Metres by which the terrain clearance may understate the shape's clearance from MuJoCo's
#: heightfield where that is below the mask's margin, on the generated terrains: the covering's
#: slack (under 3 cm) plus the flatness bound's, which is nothing over a plane and grows where a
#: steep triangle lies near a point over gentler ground (a small crater's wall within a metre). In
#: poses just above the ground the understatement is 3 mm at the median, 4 cm at the 90th
#: percentile and under 10 cm in all of 1,300 sampled (``tests/test_geometry_vs_mujoco.py``
#: checks a sample against this).
TERRAIN_TOLERANCE = 0.10

#: The body collider checks the tracks against the boom's capsule beyond this fraction of its
#: length (its first stretch holds the foot pin, which sits in the cab), the stick and the bucket,
#: and the cab against the parts from ``ARM_PARTS[BODY_CAB_FROM]`` on, the stick and the bucket:
#: the boom is hinged to the cab, and from an eighth of its length on its capsule stays 6 to 16 cm
#: from the cab's box at every pose (within the mask's margin: checked, it would mask every
#: action), from a quarter on more than 0.66 m. Within the joint ranges the tracks can be reached
#: by the boom and the bucket (the boom below about 0.02 rad over them), the cab by nothing:
#: ``tests/test_collision.py`` checks both on a grid of the ranges.
BODY_TRACKS_FROM = 0.125
BODY_CAB_FROM = 1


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


def truck_box_poses(
    poses: ScenePoses, objects: ObjectGeometry
) -> list[tuple[jax.Array, jax.Array]]:
    """World centres ``(..., 3)`` and half sizes ``(3,)`` of the truck's collision boxes."""
    out = []
    for centre, half in objects.truck_boxes:
        offset = rotate_z(jnp.asarray(centre, jnp.float32), poses.truck_yaw)
        out.append((poses.truck_centre + offset, jnp.asarray(half, jnp.float32)))
    return out


@entry_point("objects")
def dump_sdf(p: jax.Array, poses: ScenePoses, objects: ObjectGeometry) -> jax.Array:
    """Signed distance from ``(..., 3)`` points to the dump-area box, metres (negative inside)."""
    centre = poses.truck_centre + rotate_z(jnp.asarray(objects.dump_centre), poses.truck_yaw)
    return box_sdf(p, centre, poses.truck_yaw, jnp.asarray(objects.dump_half))


def arm_box_clearance(
    points: jax.Array, arm: ArmGeometry, centre: jax.Array, yaw: jax.Array, half
) -> jax.Array:
    """Clearance of the arm (boom and stick capsules, bucket sphere) from a box yawed about z.

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      arm: the arm's geometry (radii).
      centre: ``(..., 3)`` box centre; ``yaw``: ``(...)`` radians; ``half``: ``(3,)`` half sizes.

    Returns:
      ``(...)`` metres, exact; negative means penetration.
    """
    local = in_frame(points, centre, jnp.cos(yaw), jnp.sin(yaw))
    return box_checks_clearance([BoxCheck(local, tuple(half))], arm)[0]


def _rover_checks(points, poses: ScenePoses, arm, objects: ObjectGeometry) -> list[BoxCheck]:
    yaw = poses.rover_yaw
    return [
        BoxCheck(
            in_frame(points, poses.rover_centre, jnp.cos(yaw), jnp.sin(yaw)), objects.rover_half
        )
    ]


def _truck_checks(points, poses: ScenePoses, arm, objects: ObjectGeometry) -> list[BoxCheck]:
    """The truck's bed and cab, both seen from the truck's frame (one rotation of the 4
    reference points)."""
    yaw = poses.truck_yaw
    x, y, z = in_frame(points, poses.truck_centre, jnp.cos(yaw), jnp.sin(yaw))
    return [BoxCheck((x - cx, y - cy, z - cz), half) for (cx, cy, cz), half in objects.truck_boxes]


def _body_checks(points, poses, arm: ArmGeometry, objects: ObjectGeometry) -> list[BoxCheck]:
    """The tracks' box (fixed in the world) and the cab's (turned by the swing angle)."""
    del poses
    (tx, ty, tz), tracks_half = objects.tracks_box
    x, y, z = (points[..., i] for i in range(3))
    tracks = BoxCheck((x - tx, y - ty, z - tz), tracks_half, ARM_PARTS, BODY_TRACKS_FROM)
    # The swing angle from the boom pivot's bearing about the swing axis (the pivot sits at the
    # fixed bearing ``atan2(boom_offset)`` in the cab's frame): its cosine and sine directly.
    ox, oy, oz = arm.cab_origin
    fx, fy = points[..., 0, 0] - ox, points[..., 0, 1] - oy
    norm = jnp.sqrt(fx * fx + fy * fy)
    bearing = math.atan2(arm.boom_offset[1], arm.boom_offset[0])
    cb, sb = math.cos(bearing), math.sin(bearing)
    c = (fx * cb + fy * sb) / norm
    s = (fy * cb - fx * sb) / norm
    lx, ly = turn(x - ox, y - oy, c[..., None], s[..., None])
    (cx, cy, cz), cab_half = objects.cab_box
    cab = BoxCheck((lx - cx, ly - cy, z - oz - cz), cab_half, ARM_PARTS[BODY_CAB_FROM:])
    return [tracks, cab]


#: The colliders that are boxes, and the boxes each checks.
_BOX_COLLIDERS = {"rover": _rover_checks, "truck": _truck_checks, "body": _body_checks}


@entry_point("arm", "objects", "colliders")
def box_clearances(
    points: jax.Array,
    poses: ScenePoses | None,
    arm: ArmGeometry,
    objects: ObjectGeometry,
    colliders: tuple[str, ...],
) -> dict[str, jax.Array]:
    """``{collider: (...) clearance}`` of the box colliders named (of ``"rover"``, ``"truck"``,
    ``"body"``), every box of every one in one :func:`box_checks_clearance` call."""
    groups = [_BOX_COLLIDERS[name](points, poses, arm, objects) for name in colliders]
    values = iter(box_checks_clearance([check for group in groups for check in group], arm))
    return {
        name: functools.reduce(jnp.minimum, [next(values) for _ in group])
        for name, group in zip(colliders, groups)
    }


@entry_point("arm")
def rock_clearance(points: jax.Array, poses: ScenePoses, arm: ArmGeometry) -> jax.Array:
    """Signed clearance of the arm (boom and stick capsules, bucket sphere) from the rock."""
    base, elbow, tip, bucket = points_of(tuple(points[..., i] for i in range(3)))
    rock = tuple(poses.rock_centre[..., i] for i in range(3))
    to_bucket = jnp.sqrt(sum(jnp.square(p - q) for p, q in zip(bucket, rock)) + 1e-12)
    return (
        jnp.minimum(
            jnp.minimum(
                distance.segment_point_distance(base, elbow, rock) - arm.boom_radius,
                distance.segment_point_distance(elbow, tip, rock) - arm.stick_radius,
            ),
            to_bucket - arm.bucket_radius,
        )
        - poses.rock_radius
    )


@entry_point("arm", "objects")
def rover_clearance(
    points: jax.Array, poses: ScenePoses, arm: ArmGeometry, objects: ObjectGeometry
) -> jax.Array:
    """Signed clearance of the arm from the rover's box."""
    return box_clearances(points, poses, arm, objects, ("rover",))["rover"]


@entry_point("arm", "objects")
def truck_clearance(
    points: jax.Array, poses: ScenePoses, arm: ArmGeometry, objects: ObjectGeometry
) -> jax.Array:
    """Signed clearance of the arm from the truck's bed and cab."""
    return box_clearances(points, poses, arm, objects, ("truck",))["truck"]


@entry_point("arm", "objects")
def object_clearances(
    points: jax.Array, poses: ScenePoses, arm: ArmGeometry, objects: ObjectGeometry
) -> jax.Array:
    """Signed clearance of the whole arm from the rock, the rover and the truck.

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      poses: object poses, leading axes broadcastable with ``points``' leading axes.
      arm, objects: geometry.

    Returns:
      ``(..., 3)`` clearance in metres (rock, rover, truck); negative means penetration.
    """
    boxes = box_clearances(points, poses, arm, objects, ("rover", "truck"))
    return jnp.stack([rock_clearance(points, poses, arm), boxes["rover"], boxes["truck"]], axis=-1)


def covering_layout(arm: ArmGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Float32 weights ``(S, 4)`` of :func:`covering_spheres`' centres over the 4 reference
    points (``centres = weights @ points``), and their radii ``(S,)``: the boom's, the stick's
    from its second on, the bucket."""
    tb = np.linspace(0.0, 1.0, BOOM_SAMPLES + 1)
    # The stick's first centre is the boom's last, whose sphere is the larger.
    ts = np.linspace(0.0, 1.0, STICK_SAMPLES + 1)[1:]
    w = np.zeros((tb.size + ts.size + 1, 4), np.float32)
    w[: tb.size, 0], w[: tb.size, 1] = 1.0 - tb, tb
    w[tb.size : -1, 1], w[tb.size : -1, 2] = 1.0 - ts, ts
    w[-1, 3] = 1.0
    radii = np.concatenate(
        [
            np.full(tb.size, math.hypot(arm.boom_radius, arm.boom_length / BOOM_SAMPLES / 2)),
            np.full(ts.size, math.hypot(arm.stick_radius, arm.stick_length / STICK_SAMPLES / 2)),
            [arm.bucket_radius],
        ]
    ).astype(np.float32)
    return w, radii


def covering_spheres(points: jax.Array, arm: ArmGeometry) -> tuple[list[jax.Array], np.ndarray]:
    """Spheres whose union covers the arm's shape, for the terrain check.

    Each capsule (axis length ``ℓ``, radius ``R``) is covered by the spheres of radius
    ``sqrt(R² + (ℓ / 2n)²)`` centred at ``n + 1`` evenly spaced points of its axis (``n`` is
    :data:`BOOM_SAMPLES` or :data:`STICK_SAMPLES`): a point of the capsule lies within ``R`` of
    its projection on the axis and that within ``ℓ / 2n`` of a centre, at a right angle (the
    stick's first centre, the elbow, is the boom's last, whose sphere holds the stick's). The
    bucket is its own sphere. A clearance from these spheres is at most
    ``sqrt(R² + (ℓ / 2n)²) - R`` below the capsules' (:func:`covering_slack`).

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      arm: the arm's geometry.

    Returns:
      the centres' x, y, z (``(..., S)`` each) and their radii ``(S,)``, metres.
    """
    weights, radii = covering_layout(arm)
    w = jnp.asarray(weights)
    return [jnp.einsum("sk,...k->...s", w, points[..., i]) for i in range(3)], radii


def covering_slack(arm: ArmGeometry) -> dict[str, float]:
    """Metres by which :func:`covering_spheres` can understate each capsule's clearance."""
    _, radii = covering_layout(arm)
    return {
        "boom": float(radii[0]) - arm.boom_radius,
        "stick": float(radii[-2]) - arm.stick_radius,
    }


@entry_point("arm", "terrain_config")
def terrain_clearance(
    points: jax.Array,
    heights: jax.Array,
    arm: ArmGeometry,
    terrain_config: terrain_lib.TerrainConfig = terrain_lib.TerrainConfig(),
    flatness: jax.Array | None = None,
) -> jax.Array:
    """A lower bound on the arm's clearance from the terrain, ``(...)`` metres.

    The smallest over :func:`covering_spheres` of ``terrain.ground_distance`` less the sphere's
    radius: never more than the clearance of the MJCF's shape from MuJoCo's heightfield (the
    grid's triangles), and at most the covering's slack plus the flatness bound's below it.

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      heights: ``(rows, cols)`` terrain heights, metres.
      arm, terrain_config: geometry.
      flatness: ``terrain.flatness(heights, terrain_config)``, computed here when None (a
        caller that checks many poses on one terrain passes it: the environment keeps it).
    """
    (x, y, z), radii = covering_spheres(points, arm)
    return _terrain_gap(x, y, z, radii, heights, flatness, terrain_config)


def _terrain_gap(x, y, z, radii, heights, flatness, terrain_config) -> jax.Array:
    if flatness is None:
        flatness = terrain_lib.flatness(heights, terrain_config)
    clearance = terrain_lib.ground_distance(heights, flatness, x, y, z, terrain_config) - radii
    # The smallest over the spheres as a chain of elementwise minima: a reduction over a short
    # last axis runs a scalar loop per pose on a CPU (several times slower).
    return functools.reduce(jnp.minimum, [clearance[..., i] for i in range(len(radii))])


@entry_point("arm", "objects")
def body_clearance(points: jax.Array, arm: ArmGeometry, objects: ObjectGeometry) -> jax.Array:
    """Signed clearance of the arm from the machine's own tracks and cab (self-collision).

    The tracks' box (fixed in the world) is checked against the boom's capsule beyond
    :data:`BODY_TRACKS_FROM` of its length, the stick and the bucket; the cab's box (turned by the
    swing angle, read off the boom pivot's position) against the parts from
    ``ARM_PARTS[BODY_CAB_FROM]`` on, the stick and the bucket. Exact, as the other boxes.

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      arm, objects: geometry.

    Returns:
      ``(...)`` clearance in metres; negative means penetration.
    """
    return box_clearances(points, None, arm, objects, ("body",))["body"]


@entry_point("arm", "objects", "terrain_config")
def arm_clearances(
    points: jax.Array,
    poses: ScenePoses,
    heights: jax.Array,
    arm: ArmGeometry,
    objects: ObjectGeometry,
    terrain_config: terrain_lib.TerrainConfig = terrain_lib.TerrainConfig(),
    flatness: jax.Array | None = None,
) -> jax.Array:
    """Signed clearance of the whole arm from each of ``COLLIDERS``, ``(..., 5)`` metres.

    Args:
      points: ``(..., 4, 3)`` arm reference points (``scene.arm_points``).
      poses: object poses, leading axes broadcastable with ``points``' leading axes.
      heights: ``(rows, cols)`` terrain heights, metres.
      arm, objects, terrain_config: geometry.
      flatness: ``terrain.flatness(heights, terrain_config)`` (see :func:`terrain_clearance`).
    """
    boxes = box_clearances(points, poses, arm, objects, ("rover", "truck", "body"))
    ground = terrain_clearance(points, heights, arm, terrain_config, flatness)
    rock = rock_clearance(points, poses, arm)
    return jnp.stack([rock, boxes["rover"], boxes["truck"], ground, boxes["body"]], axis=-1)
