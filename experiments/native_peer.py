"""A native MuJoCo peer of the environment and of the IRL agent: NumPy + ``mujoco.batch``.

The benchmark (``experiments/bench.py``) compares the library against this: the same scene, the
same semantics, written the way one would without JAX. Physics is MuJoCo C through
``mujoco.batch.Batch`` (one simulation per episode, stepped on a thread pool over all cores);
everything else — scene poses, signed distances, events, the action mask, the lookahead and the
decision rule — is vectorised NumPy over episodes, split over the same number of threads (NumPy
releases the GIL inside its array loops).

Semantics, matched to ``excavator_jax.sim.env`` and ``excavator_jax.irl.features``:

* one decision holds the action's servo targets for ``env.substeps`` physics steps of the same
  model (the arm's dynamics alone, ``scene.load_physics_model``); after each substep the joint
  angles are clipped to their stops and the arm's clearances (rock, rover, truck, terrain, the
  machine's own body, the rover where it has moved by then) and the bucket's dump-area distance
  are evaluated at the end of the substep; the events (success, collision, timeout) are decided
  exactly as the library decides them;
* the mask: an action is allowed when, after one decision at its commanded speed, the joints stay
  within range and every clearance exceeds ``mask_margin``; no-op always;
* the lookahead: every action held for ``horizon`` decisions with joint stops, the rover
  extrapolated; spatial distances at the end of the horizon, temporal distances as the
  interpolated first crossing; ``Q`` of the modular reward; greedy ``argmax Q`` over the
  allowed actions (or a uniform random allowed action, for the throughput benchmark).

Geometry is computed in float32, as in the library; MuJoCo integrates in float64 (MJX in float32).
Finished episodes are not stepped. Terrains are scenario data here: the heightfields come from the
library's generator once, outside the timed loop (the JAX side generates them inside its timed
``reset``).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os
from collections.abc import Callable
from typing import NamedTuple

import mujoco
import mujoco.batch
import numpy as np

from excavator_jax.irl.features import LookaheadConfig
from excavator_jax.irl.modules import Module, default_modules
from excavator_jax.sim.collision import (
    BODY_CAB_FROM,
    BODY_TRACKS_FROM,
    BOOM_SPHERES,
    COLLIDERS,
    STICK_SPHERES,
)
from excavator_jax.sim.env import ACTION_DIRECTIONS, NOOP, Env
from excavator_jax.sim.scenarios import Scenarios

F32 = np.float32


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class NativeState(NamedTuple):
    """State of a batch of episodes, leading axis ``E`` (NumPy; see ``excavator_jax.sim.env.State``).

    Attributes:
      qpos, qvel: ``(E, 3)`` float64 joint angles (radians) and rates (rad/s).
      obs: ``(E, OBS_SIZE)`` float32 observation.
      mask: ``(E, 7)`` bool allowed actions.
      done, success, collided, timed_out: ``(E,)`` bool.
      collided_with: ``(E, 5)`` bool over ``collision.COLLIDERS``.
      t: ``(E,)`` int32 decisions taken.
      path_length: ``(E,)`` float32 metres travelled by the bucket.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    obs: np.ndarray
    mask: np.ndarray
    done: np.ndarray
    success: np.ndarray
    collided: np.ndarray
    timed_out: np.ndarray
    collided_with: np.ndarray
    t: np.ndarray
    path_length: np.ndarray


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


# -- the environment and the agent --------------------------------------------------------------

#: The fewest unfinished episodes a thread is given a slice of. With fewer, each NumPy call is
#: so short that handing slices to threads, which take turns for the GIL between calls, costs
#: more than it saves: 100 episodes took 1.36 s this way against 2.32 s with two threads down to
#: 4 unfinished episodes, 1,000 episodes 5.80 s against 5.73 s (medians of 3 and of 5 runs).
PER_THREAD = 64


def make_native(
    env: Env,
    scenarios: Scenarios,
    heights: np.ndarray,
    *,
    nthread: int | None = None,
    lookahead: LookaheadConfig = LookaheadConfig(),
    modules: tuple[Module, ...] | None = None,
    per_thread: int = PER_THREAD,
):
    """Build the native peer for a batch of ``E`` episodes.

    Args:
      env: the library's environment, read once for the model, the geometry and the settings.
      scenarios: ``E`` scenarios.
      heights: ``(E, rows, cols)`` float32 terrains (``terrain.generate_heightfield``).
      nthread: threads for MuJoCo and NumPy (default: all cores).
      lookahead: the agent's lookahead settings (``horizon`` decisions).
      modules: the reward's modules (the paper's two if None).
      per_thread: the fewest episodes a thread is given (see ``PER_THREAD``).

    Returns:
      A namespace with ``reset() -> NativeState``, ``step(state, actions) -> NativeState``,
      ``greedy_actions(state, params)``, ``random_actions(state, rng)`` and
      ``evaluate(params) -> NativeState`` (every episode to its end, greedy).
    """
    g = geometry_of(env)
    cfg = env.config
    modules = tuple(default_modules() if modules is None else modules)
    n = len(scenarios)
    nthread = nthread or cores()
    if per_thread < 1:
        raise ValueError(f"per_thread must be at least 1, got {per_thread}")
    sc = {k: np.asarray(v) for k, v in dataclasses.asdict(scenarios).items()}
    heights = np.ascontiguousarray(heights, F32)
    # The arm's dynamics alone, as the library steps it (``scene.load_physics_model``).
    batch = mujoco.batch.Batch(env.scene.physics_mj_model, nsim=n, nthread=nthread)
    b_qpos, b_qvel, b_ctrl = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl")
    dt, substeps = cfg.decision_dt, env.substeps
    sub_dt = dt / substeps
    pool = concurrent.futures.ThreadPoolExecutor(nthread) if nthread > 1 else None

    def sub(idx):
        return {k: v[idx] for k, v in sc.items()}

    def parallel(fn, idx, *args):
        """``fn(idx_part, *args_part)`` over slices of the episodes ``idx``, one per thread, each
        of at least ``per_thread`` episodes (fewer threads, or none, for fewer episodes)."""
        threads = min(nthread, idx.size // per_thread)
        if pool is None or threads < 2:
            return fn(idx, *args)
        parts = np.array_split(np.arange(idx.size), threads)
        futures = [pool.submit(fn, idx[p], *(a[p] for a in args)) for p in parts]
        outs = [f.result() for f in futures]
        if isinstance(outs[0], tuple):
            return tuple(np.concatenate(x) for x in zip(*outs))
        return np.concatenate(outs)

    def clearances(idx, points, times):
        """``(A, ..., 5)`` clearances of episodes ``idx`` at ``times`` ``(A, ...)``."""
        p = poses(sub(idx), times, g)
        objs = object_clearances(points, p, g)
        ground = terrain_clearance(points, heights, idx, g)
        return np.stack([*objs, ground, body_clearance(points, g)], -1), p

    def mask_of(idx, qpos, t):
        q_next = (qpos[:, None, :] + g.velocities * F32(dt)).astype(F32)  # (A, 7, 3)
        within = np.all((q_next >= g.lower) & (q_next <= g.upper), -1)
        times = ((t + 1).astype(F32) * F32(dt))[:, None]
        clear, _ = clearances(idx, arm_points(q_next, g), times)
        mask = within & np.all(clear > cfg.mask_margin, -1)
        mask[:, NOOP] = True
        return mask

    def observe(idx, qpos, qvel, t):
        time_s = t.astype(F32) * F32(dt)
        p = poses(sub(idx), time_s, g)
        bucket = arm_points(qpos.astype(F32), g)[:, 3]
        c, s = p.truck_cs
        dump = p.truck + rotate_z(np.broadcast_to(g.dump_centre, bucket.shape), c, s)
        ch, sh = p.rover_cs
        speed = sc["rover_speed"][idx][:, None]
        return np.concatenate(
            [
                qpos,
                qvel,
                p.rock - bucket,
                p.rock_radius[:, None],
                p.rover - bucket,
                speed * np.stack([ch, sh], -1),
                dump - bucket,
            ],
            -1,
        ).astype(F32)

    def reset() -> NativeState:
        batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        qpos = sc["start_qpos"].astype(np.float64)
        qvel = np.zeros((n, 3))
        t = np.zeros(n, np.int32)
        idx = np.arange(n)
        false = np.zeros(n, bool)
        return NativeState(
            qpos=qpos,
            qvel=qvel,
            obs=observe(idx, qpos, qvel, t),
            mask=parallel(mask_of, idx, qpos.astype(F32), t),
            done=false,
            success=false.copy(),
            collided=false.copy(),
            timed_out=false.copy(),
            collided_with=np.zeros((n, len(COLLIDERS)), bool),
            t=t,
            path_length=np.zeros(n, F32),
        )

    def events(idx, qpos, time_k):
        """After a substep: clearances ``(A, 5)``, dump distance ``(A,)``, bucket ``(A, 3)``."""
        points = arm_points(qpos, g)
        clear, p = clearances(idx, points, time_k)
        return clear, dump_sdf(points[:, 3], p, g), points[:, 3]

    def step(state: NativeState, actions: np.ndarray) -> NativeState:
        """Hold ``actions`` ``(E,)`` for one decision; finished episodes are left as they are."""
        idx = np.flatnonzero(~state.done)
        out = {k: v.copy() for k, v in state._asdict().items()}
        if idx.size == 0:
            return NativeState(**out)
        t0 = state.t[idx].astype(F32) * F32(dt)
        b_qpos[idx] = state.qpos[idx]
        b_qvel[idx] = state.qvel[idx]
        b_ctrl[idx] = g.velocities[actions[idx]]
        bucket = arm_points(state.qpos[idx].astype(F32), g)[:, 3]
        length = state.path_length[idx]
        hit_any = state.collided_with[idx]
        inside = np.zeros(idx.size, bool)
        for k in range(substeps):
            batch.step(ids=idx)
            qpos = np.clip(b_qpos[idx], g.lower, g.upper)
            b_qpos[idx] = qpos
            clear, dump, new_bucket = parallel(
                events, idx, qpos.astype(F32), (t0 + (k + 1) * sub_dt).astype(F32)
            )
            length = length + np.linalg.norm(new_bucket - bucket, axis=-1)
            bucket = new_bucket
            hit_any = hit_any | (clear < 0.0)
            inside = inside | ((dump < 0.0) & ~np.any(hit_any, -1))
        qpos, qvel = b_qpos[idx].copy(), b_qvel[idx].copy()
        t = state.t[idx] + 1
        collided = np.any(hit_any, -1)
        success = inside & ~collided
        timed_out = ~success & ~collided & (t >= cfg.max_decisions)
        new = {
            "qpos": qpos,
            "qvel": qvel,
            "obs": observe(idx, qpos, qvel, t),
            "mask": parallel(mask_of, idx, qpos.astype(F32), t),
            "done": success | collided | timed_out,
            "success": success,
            "collided": collided,
            "timed_out": timed_out,
            "collided_with": hit_any,
            "t": t.astype(np.int32),
            "path_length": length.astype(F32),
        }
        for key, value in new.items():
            out[key][idx] = value
        return NativeState(**out)

    steps = np.arange(lookahead.horizon + 1, dtype=F32)
    spatial_k = lookahead.horizon if lookahead.spatial_step is None else lookahead.spatial_step

    def q_values(idx, qpos, t, r, log_gamma):
        """``(A, 7)`` action values of the modular reward from the lookahead (``features``)."""
        q = qpos[:, None, None, :] + g.velocities[None, :, None, :] * (steps[:, None] * F32(dt))
        q = np.clip(q, g.lower, g.upper).astype(F32)  # (A, 7, H+1, 3)
        points = arm_points(q, g)
        times = ((t.astype(F32)[:, None] + steps) * F32(dt))[:, None, :]  # (A, 1, H+1)
        scen = sub(idx)
        p = poses(scen, times, g)
        pk = poses(scen, times[:, :, spatial_k], g)  # (A, 1)
        bucket_k = points[:, :, spatial_k, 3]
        rr = F32(g.bucket_radius)
        spatial = np.maximum(
            np.stack(
                [
                    np.linalg.norm(bucket_k - pk.rock, axis=-1) - pk.rock_radius - rr,
                    box_sdf_local(
                        rotate_z(bucket_k - pk.rover, pk.rover_cs[0], -pk.rover_cs[1]),
                        g.rover_half,
                    )
                    - rr,
                    dump_sdf(bucket_k, pk, g),
                ],
                -1,
            ),
            0.0,
        )
        rock, rover = object_clearances(points, p, g, truck=False)
        dump = dump_sdf(points[..., 3, :], p, g)
        temporal = first_crossing(np.stack([rock, rover, dump], -2), lookahead.cap)  # (A, 7, 3)
        feats = {"spatial": spatial, "temporal": temporal}
        q = np.zeros(temporal.shape[:2], F32)
        for i, m in enumerate(modules):
            d = feats[m.distance][..., list(m.object_indices)]
            q = q + F32(r[i] * m.unit_reward) * np.sum(np.exp(d * log_gamma[i]), -1)
        return q

    def greedy_actions(state: NativeState, params: dict) -> np.ndarray:
        """``argmax Q`` over the allowed actions for the unfinished episodes (no-op for others)."""
        r = np.asarray(params["r"], F32)
        log_gamma = np.log(np.asarray(params["gamma"], F32))
        eta = F32(params["eta"])
        idx = np.flatnonzero(~state.done)
        actions = np.full(n, NOOP, np.int32)
        if idx.size:
            q = parallel(
                lambda i, qp, tt: q_values(i, qp, tt, r, log_gamma),
                idx,
                state.qpos[idx].astype(F32),
                state.t[idx],
            )
            logits = np.where(state.mask[idx], q / eta, -np.inf)
            actions[idx] = np.argmax(logits, -1)
        return actions

    def random_actions(state: NativeState, rng: np.random.Generator) -> np.ndarray:
        """A uniformly random allowed action per episode."""
        noise = rng.random(state.mask.shape)
        return np.argmax(np.where(state.mask, noise, -1.0), -1).astype(np.int32)

    def evaluate(params: dict) -> NativeState:
        state = reset()
        for _ in range(cfg.max_decisions):
            if state.done.all():
                break
            state = step(state, greedy_actions(state, params))
        return state

    return NativePeer(reset, step, greedy_actions, random_actions, evaluate, batch)


class NativePeer(NamedTuple):
    """The functions of ``make_native`` (closures over one ``mujoco.batch.Batch``)."""

    reset: Callable[[], NativeState]
    step: Callable[[NativeState, np.ndarray], NativeState]
    greedy_actions: Callable[[NativeState, dict], np.ndarray]
    random_actions: Callable[[NativeState, np.random.Generator], np.ndarray]
    evaluate: Callable[[dict], NativeState]
    batch: mujoco.batch.Batch
