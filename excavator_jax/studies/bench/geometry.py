"""The native peer's geometry: the scene's signed distances in NumPy, over leading axes.

The same clearances as ``excavator_jax.sim.collision`` (the MJCF's shape: the boom's and the
stick's capsules and the bucket's sphere, exact against the rock's sphere and the boxes of the
rover, the truck, the tracks and the cab; spheres covering the arm against the grid's triangles,
bounded by the terrain's flatness), the same object poses as the scenarios give, the bucket's
distance to the dump area and the lookahead's first crossing (``excavator_jax.irl.features``),
written as one would without JAX: every function broadcasts over leading axes ``(...)`` of
episodes, actions and steps, in float32 as the library computes them. ``native`` builds the
peer's environment and agent on these.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from excavator_jax.sim.collision import (
    ARM_PARTS,
    BODY_CAB_FROM,
    BODY_TRACKS_FROM,
    covering_layout,
)
from excavator_jax.sim.env import ACTION_DIRECTIONS, Env
from excavator_jax.sim.terrain import FLATNESS_STEPS, flatness_reach

F32 = np.float32


@dataclasses.dataclass(frozen=True)
class Geometry:
    """The scene's constants as NumPy float32 (read from the library's env once)."""

    cab: np.ndarray  # (3,) swing-axis origin
    boom_offset: np.ndarray  # (3,) boom pivot in the cab frame
    boom_length: float
    stick_length: float
    bucket_offset: tuple[float, float]
    cover_weights: np.ndarray  # (4, S) the terrain check's covering spheres over the arm points
    cover_radii: np.ndarray  # (S,) their radii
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
    max_abs_height: float
    flatness_reach: float


def geometry_of(env: Env) -> Geometry:
    arm, objects, terrain = env.arm, env.objects, env.config.terrain
    weights, radii = covering_layout(arm)
    return Geometry(
        cab=np.asarray(arm.cab_origin, F32),
        boom_offset=np.asarray(arm.boom_offset, F32),
        boom_length=arm.boom_length,
        stick_length=arm.stick_length,
        bucket_offset=arm.bucket_offset,
        cover_weights=np.ascontiguousarray(weights.T, F32),
        cover_radii=radii.astype(F32),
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
        max_abs_height=terrain.max_abs_height,
        flatness_reach=flatness_reach(terrain),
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


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over a last axis of 3 (written out: NumPy reductions over 3 are slow)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def covering_centres(points: np.ndarray, g: Geometry) -> np.ndarray:
    """``(..., 4, 3)`` arm points -> ``(..., 3, S)`` centres of the covering spheres, by
    coordinate (``collision.covering_spheres``).

    Coordinates come first and spheres last, so every later operation runs over contiguous
    rows of ``S``.
    """
    # einsum's own loop, not BLAS: a BLAS thread pool would fight the peer's threads.
    p = np.ascontiguousarray(np.swapaxes(points, -1, -2))  # (..., 3, 4)
    return np.einsum("...k,ks->...s", p, g.cover_weights)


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


def _excess(p, h):
    return p - np.clip(p, -h, h)


def segment_box_sdf(a, b, half) -> np.ndarray:
    """``min_t sdf(a + t (b - a))`` to the box of half sizes ``half`` at the origin, for segments
    with ends ``a``, ``b`` (``(x, y, z)`` tuples of ``(...)`` arrays, box frame): the closed form
    of ``collision.segment_box_sdf`` (the outside minimiser between the candidates where the
    squared distance's slope changes sign, the inside minimum from the pairs of lines)."""
    half = [F32(h) for h in half]
    v = [bi - ai for ai, bi in zip(a, b)]
    zero = np.zeros(np.broadcast_shapes(*(vi.shape for vi in v)), F32)
    candidates = [zero, zero + F32(1.0)]
    for ai, vi, h in zip(a, v, half):
        inverse = vi / (vi * vi + F32(1e-12))
        candidates += [np.clip((h - ai) * inverse, 0, 1), np.clip((-h - ai) * inverse, 0, 1)]
    big = F32(1e9)
    lo, hi, slope_lo, slope_hi = zero, zero + F32(1.0), zero - big, zero + big
    for t in candidates:
        slope = sum(vi * _excess(ai + t * vi, h) for ai, vi, h in zip(a, v, half))
        falling, rising = slope <= 0, slope >= 0
        lo = np.where(falling, np.maximum(lo, t), lo)
        slope_lo = np.where(falling, np.maximum(slope_lo, slope), slope_lo)
        hi = np.where(rising, np.minimum(hi, t), hi)
        slope_hi = np.where(rising, np.minimum(slope_hi, slope), slope_hi)
    span = slope_hi - slope_lo
    t = np.where(span > 0, lo - slope_lo * (hi - lo) / np.where(span > 0, span, F32(1.0)), lo)
    t = np.clip(t, 0, 1)
    outside = np.sqrt(
        sum(np.square(_excess(ai + t * vi, h)) for ai, vi, h in zip(a, v, half)) + F32(1e-12)
    )
    sign = [np.where(vi >= 0, F32(1.0), F32(-1.0)) for vi in v]
    speed = [np.abs(vi) for vi in v]
    rise = [si * ai - h for si, ai, h in zip(sign, a, half)]
    fall = [-si * ai - h for si, ai, h in zip(sign, a, half)]
    depth = np.maximum.reduce(rise + [f - sf for f, sf in zip(fall, speed)] + [zero - min(half)])
    for i, j in ((0, 1), (0, 2), (1, 2)):
        inverse = F32(1.0) / (speed[i] + speed[j] + F32(1e-12))
        depth = np.maximum(depth, rise[i] + speed[i] * inverse * (fall[j] - rise[i]))
        depth = np.maximum(depth, rise[j] + speed[j] * inverse * (fall[i] - rise[j]))
    return (outside + np.minimum(depth, 0)).astype(F32)


def parts_box_clearance(local: np.ndarray, g: Geometry, half, parts=ARM_PARTS, boom_from=0.0):
    """Smallest clearance of the arm's ``parts`` from a box, ``(...)``: ``local`` the 4 arm points
    ``(..., 4, 3)`` in the box's frame (the boom checked beyond ``boom_from`` of its length)."""
    p = [tuple(local[..., i, k] for k in range(3)) for i in range(4)]
    out = []
    if "boom" in parts:
        foot = (
            p[0]
            if boom_from == 0.0
            else tuple(a + F32(boom_from) * (b - a) for a, b in zip(*p[:2]))
        )
        out.append(segment_box_sdf(foot, p[1], half) - F32(g.boom_radius))
    if "stick" in parts:
        out.append(segment_box_sdf(p[1], p[2], half) - F32(g.stick_radius))
    if "bucket" in parts:
        out.append(box_sdf_local(local[..., 3, :], half) - F32(g.bucket_radius))
    return np.minimum.reduce(out)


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
    rover = parts_box_clearance(_local(points, p.rover, p.rover_cs), g, g.rover_half)
    out = [rock, rover]
    if truck:
        local = _local(points, p.truck, p.truck_cs)
        out.append(
            np.minimum.reduce([parts_box_clearance(local - c, g, h) for c, h in g.truck_boxes])
        )
    return out


def body_clearance(points: np.ndarray, g: Geometry) -> np.ndarray:
    """Clearance of the arm from the tracks (the boom beyond ``BODY_TRACKS_FROM``, the stick, the
    bucket) and the cab (the stick and the bucket), ``(...)`` metres."""
    centre, half = g.tracks_box
    tracks = parts_box_clearance(points - centre, g, half, boom_from=BODY_TRACKS_FROM)
    foot = points[..., 0, :] - g.cab
    swing = np.arctan2(foot[..., 1], foot[..., 0]) - np.arctan2(g.boom_offset[1], g.boom_offset[0])
    c, s = np.cos(swing)[..., None], np.sin(swing)[..., None]
    centre, half = g.cab_box
    cab_local = rotate_z(points - g.cab, c, -s) - centre
    cab = parts_box_clearance(cab_local, g, half, ARM_PARTS[BODY_CAB_FROM:])
    return np.minimum(tracks, cab).astype(F32)


def dump_sdf(bucket: np.ndarray, p: Poses, g: Geometry) -> np.ndarray:
    """Signed distance of the bucket ``(..., 3)`` to the dump-area box, ``(...)`` metres."""
    c, s = p.truck_cs
    local = rotate_z(bucket - p.truck, c, -s) - g.dump_centre
    return box_sdf_local(local, g.dump_half)


def terrain_clearance(
    points: np.ndarray,
    heights: np.ndarray,
    flatness: np.ndarray,
    episodes: np.ndarray,
    g: Geometry,
) -> np.ndarray:
    """A lower bound on the arm's clearance from the terrain (``collision.terrain_clearance``):
    over the covering spheres, the vertical gap to the grid's triangles under each centre times
    the flatness of its cell (``terrain.ground_distance``) less its radius, ``(...)``.

    Args:
      points: ``(..., 4, 3)`` arm points of episodes ``episodes`` ``(...)``.
      heights, flatness: ``(E, rows, cols)`` terrains (metres) and their ``terrain.flatness``.
    """
    centres = covering_centres(points, g)  # (..., 3, S)
    x, y, z = centres[..., 0, :], centres[..., 1, :], centres[..., 2, :]
    e = g.half_extent
    u = np.clip((x + e) / (2 * e) * (g.cols - 1), 0.0, g.cols - 1.0)
    v = np.clip((y + e) / (2 * e) * (g.rows - 1), 0.0, g.rows - 1.0)
    i0 = np.clip(np.floor(v), 0, g.rows - 2).astype(np.int32)
    j0 = np.clip(np.floor(u), 0, g.cols - 2).astype(np.int32)
    fu, fv = (u - j0).astype(F32), (v - i0).astype(F32)
    k = episodes.reshape(episodes.shape + (1,) * (u.ndim - 1))
    # MuJoCo's triangles: the diagonal from node (i0, j0) to (i0 + 1, j0 + 1).
    upper = fv > fu
    h00, h11 = heights[k, i0, j0], heights[k, i0 + 1, j0 + 1]
    corner = heights[k, np.where(upper, i0 + 1, i0), np.where(upper, j0, j0 + 1)]
    big, small = np.maximum(fu, fv), np.minimum(fu, fv)
    gap = z - (h00 + big * (corner - h00) + small * (h11 - corner))
    cosine = flatness[k, i0, j0].astype(F32) * F32(1.0 / FLATNESS_STEPS)
    beyond = np.maximum(F32(g.flatness_reach), z - F32(g.max_abs_height))
    return np.min(np.minimum(gap * cosine, beyond) - g.cover_radii, -1)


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
