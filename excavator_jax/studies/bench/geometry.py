"""The native peer's geometry: the scene's signed distances in NumPy, over leading axes.

The same clearances as ``excavator_jax.sim.collision`` (the arm as capsules against the rock and
as spheres against the boxes of the rover, the truck, the tracks and the cab; the spheres against
the bilinear terrain), the same object poses as the scenarios give, the bucket's distance to the
dump area and the lookahead's first crossing (``excavator_jax.irl.features``), written as one
would without JAX: every function broadcasts over leading axes ``(...)`` of episodes, actions
and steps, in float32 as the library computes them. ``native`` builds the peer's environment and
agent on these.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from excavator_jax.sim.collision import BODY_CAB_FROM, BODY_TRACKS_FROM, BOOM_SPHERES, STICK_SPHERES
from excavator_jax.sim.env import ACTION_DIRECTIONS, Env

F32 = np.float32


@dataclasses.dataclass(frozen=True)
class Geometry:
    """The scene's constants as NumPy float32 (read from the library's env once)."""

    cab: np.ndarray  # (3,) swing-axis origin
    boom_offset: np.ndarray  # (3,) boom pivot in the cab frame
    boom_length: float
    stick_length: float
    bucket_offset: tuple[float, float]
    radii: np.ndarray  # (S,) sphere radii: boom, stick, bucket
    boom_radius: float
    stick_radius: float
    bucket_radius: float
    lower: np.ndarray  # (3,) joint stops, radians
    upper: np.ndarray
    velocities: np.ndarray  # (7, 3) commanded joint speeds of each action, rad/s
    truck_boxes: tuple[tuple[np.ndarray, np.ndarray], ...]  # (centre, half) in the truck frame
    tracks_box: tuple[np.ndarray, np.ndarray]  # (centre, half), world frame
    cab_box: tuple[np.ndarray, np.ndarray]  # (centre, half), cab frame from the swing axis
    dump_centre: np.ndarray
    dump_half: np.ndarray
    rover_half: np.ndarray
    rock_embed: float
    half_extent: float  # terrain grid
    rows: int
    cols: int


def geometry_of(env: Env) -> Geometry:
    arm, objects, terrain = env.arm, env.objects, env.config.terrain
    radii = np.concatenate(
        [
            np.full(BOOM_SPHERES, arm.boom_radius),
            np.full(STICK_SPHERES, arm.stick_radius),
            [arm.bucket_radius],
        ]
    ).astype(F32)
    return Geometry(
        cab=np.asarray(arm.cab_origin, F32),
        boom_offset=np.asarray(arm.boom_offset, F32),
        boom_length=arm.boom_length,
        stick_length=arm.stick_length,
        bucket_offset=arm.bucket_offset,
        radii=radii,
        boom_radius=arm.boom_radius,
        stick_radius=arm.stick_radius,
        bucket_radius=arm.bucket_radius,
        lower=np.asarray(arm.joint_lower, F32),
        upper=np.asarray(arm.joint_upper, F32),
        velocities=(ACTION_DIRECTIONS * np.asarray(arm.joint_speed, F32)).astype(F32),
        truck_boxes=tuple((np.asarray(c, F32), np.asarray(h, F32)) for c, h in objects.truck_boxes),
        tracks_box=tuple(np.asarray(x, F32) for x in objects.tracks_box),
        cab_box=tuple(np.asarray(x, F32) for x in objects.cab_box),
        dump_centre=np.asarray(objects.dump_centre, F32),
        dump_half=np.asarray(objects.dump_half, F32),
        rover_half=np.asarray(objects.rover_half, F32),
        rock_embed=objects.rock_embed,
        half_extent=terrain.half_extent,
        rows=terrain.rows,
        cols=terrain.cols,
    )


# -- geometry, broadcasting over leading axes -------------------------------------------------


def arm_points(q: np.ndarray, g: Geometry) -> np.ndarray:
    """``(..., 3)`` joint angles -> ``(..., 4, 3)`` boom pivot, stick pivot, stick tip, bucket."""
    swing, boom, stick = q[..., 0], q[..., 1], q[..., 2]
    ox, oy, oz = g.boom_offset
    elbow = boom + stick
    bx, bz = g.bucket_offset
    cb, sb, ce, se = np.cos(boom), np.sin(boom), np.cos(elbow), np.sin(elbow)
    r1, z1 = ox + g.boom_length * cb, oz + g.boom_length * sb
    radial = np.stack(
        [np.full_like(boom, ox), r1, r1 + g.stick_length * ce, r1 + bx * ce - bz * se], -1
    )
    height = np.stack(
        [np.full_like(boom, oz), z1, z1 + g.stick_length * se, z1 + bx * se + bz * ce], -1
    )
    c, s = np.cos(swing)[..., None], np.sin(swing)[..., None]
    x = g.cab[0] + c * radial - s * oy
    y = g.cab[1] + s * radial + c * oy
    return np.stack([x, y, g.cab[2] + height], -1).astype(F32)


def _sphere_weights() -> np.ndarray:
    """``(4, S)``: each sphere centre as a weighted sum of the four arm points."""
    tb = np.linspace(0.0, 1.0, BOOM_SPHERES)
    ts = np.linspace(0.0, 1.0, STICK_SPHERES)
    w = np.zeros((4, BOOM_SPHERES + STICK_SPHERES + 1))
    w[0, :BOOM_SPHERES], w[1, :BOOM_SPHERES] = 1 - tb, tb
    w[1, BOOM_SPHERES:-1], w[2, BOOM_SPHERES:-1] = 1 - ts, ts
    w[3, -1] = 1.0
    return w.astype(F32)


_SPHERE_WEIGHTS = _sphere_weights()


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over a last axis of 3 (written out: NumPy reductions over 3 are slow)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def sphere_centres(points: np.ndarray) -> np.ndarray:
    """``(..., 4, 3)`` arm points -> ``(..., 3, S)`` centres of the arm's spheres, by coordinate.

    Coordinates come first and spheres last, so every later operation runs over contiguous
    rows of ``S``. The centres are affine in the points, so this may be applied to points
    already moved into an object's frame (cheaper than moving every sphere).
    """
    # einsum's own loop, not BLAS: a BLAS thread pool would fight the peer's threads.
    p = np.ascontiguousarray(np.swapaxes(points, -1, -2))  # (..., 3, 4)
    return np.einsum("...k,ks->...s", p, _SPHERE_WEIGHTS)


def rotate_z(v: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rotate ``(..., 3)`` vectors by the angle of cosine ``c`` and sine ``s`` (``(...)``)."""
    x = c * v[..., 0] - s * v[..., 1]
    y = s * v[..., 0] + c * v[..., 1]
    return np.stack([x, y, v[..., 2]], -1)


def _box_sdf(qx: np.ndarray, qy: np.ndarray, qz: np.ndarray) -> np.ndarray:
    """Box signed distance from the per-axis excesses ``|p| - half``."""
    zero = F32(0.0)
    outside = np.sqrt(
        np.square(np.maximum(qx, zero))
        + np.square(np.maximum(qy, zero))
        + np.square(np.maximum(qz, zero))
        + F32(1e-12)
    )
    return outside + np.minimum(np.maximum(np.maximum(qx, qy), qz), zero)


def box_sdf_local(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance of points ``(..., 3)`` given in a box's frame, ``(...)`` metres."""
    return _box_sdf(*(np.abs(p[..., i]) - half[i] for i in range(3)))


def spheres_box_sdf(centres: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance of sphere centres ``(..., 3, S)`` (box frame) to the box, ``(..., S)``."""
    return _box_sdf(*(np.abs(centres[..., i, :]) - half[i] for i in range(3)))


def segment_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(dot3(p - a, ab) / (dot3(ab, ab) + F32(1e-9)), 0.0, 1.0)
    d = p - (a + t[..., None] * ab)
    return np.sqrt(dot3(d, d) + F32(1e-12))


class Poses(NamedTuple):
    """Object poses, leading axes ``(E, ...)`` broadcastable with the arm's."""

    rock: np.ndarray  # (..., 3)
    rock_radius: np.ndarray  # (...)
    rover: np.ndarray  # (..., 3)
    rover_cs: tuple[np.ndarray, np.ndarray]  # cos, sin of the heading
    truck: np.ndarray  # (..., 3)
    truck_cs: tuple[np.ndarray, np.ndarray]


def poses(sc: dict, time_s: np.ndarray, g: Geometry) -> Poses:
    """Poses of ``E`` scenarios (arrays ``(E, ...)``) at ``time_s`` ``(E, *tail)`` seconds."""
    tail = time_s.ndim - 1

    def b(x):  # (E, k...) -> (E, 1..., k...)
        return x.reshape(x.shape[:1] + (1,) * tail + x.shape[1:])

    heading, speed = b(sc["rover_heading"]), b(sc["rover_speed"])
    ch, sh = np.cos(heading), np.sin(heading)
    rover_xy = b(sc["rover_xy"]) + (speed * time_s)[..., None] * np.stack([ch, sh], -1)
    shape = time_s.shape
    radius = np.broadcast_to(b(sc["rock_radius"]), shape)
    rock = np.concatenate(
        [np.broadcast_to(b(sc["rock_xy"]), shape + (2,)), (g.rock_embed * radius)[..., None]], -1
    )
    rover = np.concatenate([rover_xy, np.full(shape + (1,), g.rover_half[2], F32)], -1, dtype=F32)
    yaw = b(sc["truck_yaw"])
    truck = np.concatenate([b(sc["truck_xy"]), np.zeros(b(sc["truck_yaw"]).shape + (1,), F32)], -1)
    return Poses(rock.astype(F32), radius, rover, (ch, sh), truck, (np.cos(yaw), np.sin(yaw)))


def _local(points: np.ndarray, centre: np.ndarray, cs) -> np.ndarray:
    """Points ``(..., P, 3)`` in the frame of a yawed body at ``centre`` ``(..., 3)``."""
    c, s = cs
    return rotate_z(points - centre[..., None, :], c[..., None], -s[..., None])


def object_clearances(
    points: np.ndarray, p: Poses, g: Geometry, truck: bool = True
) -> list[np.ndarray]:
    """Clearances of the whole arm from the rock, the rover (and the truck), each ``(...)``."""
    b0, b1, b2, b3 = (points[..., i, :] for i in range(4))
    rc = p.rock
    rock = (
        np.minimum(
            np.minimum(
                segment_distance(b0, b1, rc) - F32(g.boom_radius),
                segment_distance(b1, b2, rc) - F32(g.stick_radius),
            ),
            np.sqrt(dot3(b3 - rc, b3 - rc) + F32(1e-12)) - F32(g.bucket_radius),
        )
        - p.rock_radius
    )
    rover_local = sphere_centres(_local(points, p.rover, p.rover_cs))
    rover = np.min(spheres_box_sdf(rover_local, g.rover_half) - g.radii, -1)
    out = [rock, rover]
    if truck:
        local = _local(points, p.truck, p.truck_cs)
        out.append(
            np.minimum.reduce(
                [
                    np.min(spheres_box_sdf(sphere_centres(local - c), h) - g.radii, -1)
                    for c, h in g.truck_boxes
                ]
            )
        )
    return out


def body_clearance(points: np.ndarray, g: Geometry) -> np.ndarray:
    """Clearance of the arm from the tracks and (stick and bucket) the cab, ``(...)`` metres."""
    centre, half = g.tracks_box
    tracks_local = sphere_centres(points - centre)[..., BODY_TRACKS_FROM:]
    tracks = np.min(spheres_box_sdf(tracks_local, half) - g.radii[BODY_TRACKS_FROM:], -1)
    foot = points[..., 0, :] - g.cab
    swing = np.arctan2(foot[..., 1], foot[..., 0]) - np.arctan2(g.boom_offset[1], g.boom_offset[0])
    c, s = np.cos(swing)[..., None], np.sin(swing)[..., None]
    centre, half = g.cab_box
    cab_local = sphere_centres(rotate_z(points - g.cab, c, -s) - centre)[..., BODY_CAB_FROM:]
    cab = np.min(spheres_box_sdf(cab_local, half) - g.radii[BODY_CAB_FROM:], -1)
    return np.minimum(tracks, cab).astype(F32)


def dump_sdf(bucket: np.ndarray, p: Poses, g: Geometry) -> np.ndarray:
    """Signed distance of the bucket ``(..., 3)`` to the dump-area box, ``(...)`` metres."""
    c, s = p.truck_cs
    local = rotate_z(bucket - p.truck, c, -s) - g.dump_centre
    return box_sdf_local(local, g.dump_half)


def terrain_clearance(
    points: np.ndarray, heights: np.ndarray, episodes: np.ndarray, g: Geometry
) -> np.ndarray:
    """Lowest gap between the arm's spheres and the terrain under them (bilinear), ``(...)``."""
    centres = sphere_centres(points)  # (..., 3, S)
    e = g.half_extent
    u = np.clip((centres[..., 0, :] + e) / (2 * e) * (g.cols - 1), 0.0, g.cols - 1.0)
    v = np.clip((centres[..., 1, :] + e) / (2 * e) * (g.rows - 1), 0.0, g.rows - 1.0)
    i0 = np.clip(np.floor(v), 0, g.rows - 2).astype(np.int32)
    j0 = np.clip(np.floor(u), 0, g.cols - 2).astype(np.int32)
    fv, fu = v - i0, u - j0
    k = episodes.reshape(episodes.shape + (1,) * (u.ndim - 1))
    h = heights[k, i0, j0] * (1 - fu) + heights[k, i0, j0 + 1] * fu
    h = (1 - fv) * h + fv * (heights[k, i0 + 1, j0] * (1 - fu) + heights[k, i0 + 1, j0 + 1] * fu)
    return np.min(centres[..., 2, :] - g.radii - h, -1)


def first_crossing(s: np.ndarray, cap: float) -> np.ndarray:
    """Interpolated first step where ``s`` ``(..., H+1)`` drops to <= 0 (``features``' rule)."""
    positive = s > 0
    alive = np.cumprod(positive, axis=-1)
    before, after = s[..., :-1], s[..., 1:]
    first = alive[..., :-1] * (1 - positive[..., 1:])
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.clip(before / np.where(first > 0, before - after, 1.0), 0.0, 1.0)
    steps = np.arange(s.shape[-1] - 1, dtype=F32)
    crossed = np.sum(first * (steps + frac), -1)
    out = np.where(alive[..., -1] > 0, F32(cap), crossed)
    return np.where(positive[..., 0], out, F32(0.0)).astype(F32)
