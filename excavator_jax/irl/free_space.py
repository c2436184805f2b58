"""The grid of the arm's joint space the path distance lives on, and its free nodes.

The path distance (``irl.path``) is a shortest time through the arm's free configurations. This
module lays the grid over the joint ranges and decides, per scenario, which nodes are free and
which are goals.

**The grid.** Nodes along each joint (swing, boom, stick) are ``PathConfig.cell_decisions``
decisions of motion apart (0.12, 0.06 and 0.08 rad at the default two decisions), centred in the
joint's range: 51 × 27 × 26 nodes.

**Free nodes and goals.** A node is free where the arm's clearance (``sim.collision``: the
boom's and the stick's capsules and the bucket's sphere) from the rock, the truck, the terrain and
the machine's own body exceeds ``PathConfig.margin``; the rover moves, so it stays the obstacle
module's job (and the mask's). A node is a goal where it is free and the bucket's centre is inside
the dump area (``collision.dump_sdf < 0``). What does not depend on the scenario is computed once,
on the host (:func:`path_grid`): the arm's reference points and the terrain check's covering
spheres at every (boom, stick) pose in the vertical plane the swing turns, the body's clearance at
every node, the spheres that no terrain can reach or miss. Per scenario, only the clearances of
those from the rock, the truck and the terrain are left:

* the rock, at every node: three distances in the arm's plane;
* the truck, on the :data:`TRUCK_ROWS` swing rows that can see it (its boxes, widened by the
  arm's reach and the margin, seen from the swing axis; every row when they do not fit), with
  ``collision.truck_clearance`` itself; the dump area lies over the truck's bed, so the goals are
  looked for on those rows only;
* the terrain, for the covering spheres that some terrain could bring within the margin: the
  environment's bound (``terrain.ground_distance``, with the scenario's ``terrain.flatness``).
  Which spheres those are is decided on the host for each level of :data:`TERRAIN_COSINES`; a
  scenario's terrain is checked on the table of the gentlest level it keeps to (the largest
  cosine its steepest cell reaches), down to :data:`STEEPEST_COSINE` (every generated
  terrain); a terrain with a steeper cell anywhere checks every sphere.

These are ``collision.arm_clearances`` at the nodes; ``tests/test_path.py`` checks that both agree
at every node.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core.errors import InputError
from excavator_jax.sim import collision, terrain
from excavator_jax.sim.env import Env
from excavator_jax.sim.scene import arm_points

__all__ = [
    "STEEPEST_COSINE",
    "TERRAIN_COSINES",
    "TRUCK_ROWS",
    "PathConfig",
    "PathGrid",
    "free_and_goal",
    "free_space",
    "grid_axes",
    "path_grid",
]

#: Swing rows on which the truck's clearance is computed when its boxes fit in them (it spans
#: 6 to 13 of the 51 rows in the library's LHS layouts); every row otherwise.
TRUCK_ROWS = 16

#: The terrain check looks at the covering spheres that a terrain whose steepest cell has at
#: least one of these cosines (``terrain.flatness``: 45.6° and 60°) could bring within the
#: margin, on the table of the largest cosine the scenario's terrain keeps to: the gentler the
#: terrain, the fewer spheres stand within its reach (about 54,600 sphere checks per scenario at
#: 0.7, 133,700 at 0.5). The generated terrains' steepest cells, crater walls, have 34–54°
#: (cosines 0.58–0.93, 0.71 or more for 99 % of them; ``tests/test_path.py``).
TERRAIN_COSINES = (0.7, 0.5)

#: The smallest of :data:`TERRAIN_COSINES`: a steeper terrain checks every sphere.
STEEPEST_COSINE = TERRAIN_COSINES[-1]


@dataclasses.dataclass(frozen=True)
class PathConfig:
    """Settings of the path distance.

    Attributes:
      cell_decisions: decisions of motion between neighbouring nodes along every joint (the
        grid's resolution); the joint with the fewest nodes must have at most 32.
      margin: metres; a node is free where the arm's clearance from the rock, the truck, the
        terrain and the machine's body exceeds it.
      unreachable: decisions; what a pose off the field (none of the nodes around it has a
        distance) reads: twice the episode's 150 decisions, farther than anything that can be
        reached.
      step: decisions; an action's path distance is read where holding it this long leads
        (``env.hold_action``; 1: the next decision's pose, where the field's descent holds).
    """

    cell_decisions: float = 2.0
    margin: float = 0.2
    unreachable: float = 300.0
    step: int = 1


class PathGrid(NamedTuple):
    """The grid, and what of the arm on it does not depend on the scenario (NumPy, host).

    ``P = K * B`` (stick, boom) poses, the boom's fastest (so that the free nodes of one
    (swing, boom) pair are a row's elements ``B`` apart: ``path`` packs them into a word); the
    arm lies in a vertical plane through the swing axis, turned by the swing angle, so each is
    described in that plane.

    Attributes:
      lower: ``(3,)`` radians, the first node's angles; spacing: ``(3,)`` radians per cell.
      shape: ``(S, B, K)`` nodes along swing, boom, stick.
      swing: ``(S,)`` radians, the rows' swing angles.
      radial, height: ``(P, 4)`` metres, the arm's reference points (``scene.ARM_SITES``) from
        the swing axis and above the cab's origin.
      sphere_radial, sphere_height: ``(P, Q)`` the same of the centres of the terrain check's
        ``Q`` covering spheres (``collision.covering_spheres``).
      radii: ``(Q,)`` the covering spheres' radii, metres.
      body_free: ``(S, P)`` bool, clear of the machine's body by more than the margin.
    """

    lower: np.ndarray
    spacing: np.ndarray
    shape: tuple[int, int, int]
    swing: np.ndarray
    radial: np.ndarray
    height: np.ndarray
    sphere_radial: np.ndarray
    sphere_height: np.ndarray
    radii: np.ndarray
    body_free: np.ndarray


def grid_axes(env: Env, config: PathConfig) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """``(lower (3,), spacing (3,), shape)``: nodes ``cell_decisions`` decisions apart, centred
    in each joint's range.

    Raises:
      InputError: a resolution that leaves a joint fewer than 2 nodes or more than 32 on every
        joint.
    """
    lo, hi = np.asarray(env.arm.joint_lower), np.asarray(env.arm.joint_upper)
    spacing = config.cell_decisions * np.asarray(env.arm.joint_speed) * env.config.decision_dt
    if not config.cell_decisions > 0:
        raise InputError(f"path: cell_decisions must be positive, got {config.cell_decisions}")
    nodes = np.floor((hi - lo) / spacing + 1e-6).astype(int) + 1
    if nodes.min() < 2 or nodes.min() > 32:
        raise InputError(
            f"path: cell_decisions {config.cell_decisions} gives {tuple(nodes)} nodes; the "
            "coarsest joint needs 2 to 32"
        )
    lower = lo + (hi - lo - (nodes - 1) * spacing) / 2
    return lower, spacing, tuple(int(n) for n in nodes)


@functools.partial(jax.jit, static_argnames=("env",))
def _arm_geometry(planar: jax.Array, nodes: jax.Array, *, env: Env):
    """The arm's reference points and spheres at ``planar`` poses, and its body's clearance at
    ``nodes``: one program (op by op, the first grid of a process would compile each op)."""
    points = arm_points(planar, env.arm)
    centres, _ = collision.covering_spheres(points, env.arm)
    body = collision.body_clearance(arm_points(nodes, env.arm), env.arm, env.objects)
    return points, jnp.stack(centres, -1), body


def path_grid(env: Env, config: PathConfig) -> PathGrid:
    """The grid of ``env``'s arm at ``config``'s resolution, on the host (traced functions
    build it once per program; it is constant in their code)."""
    lower, spacing, shape = grid_axes(env, config)
    axes = [lower[i] + spacing[i] * np.arange(shape[i]) for i in range(3)]
    swing, stick, boom = np.meshgrid(axes[0], axes[2], axes[1], indexing="ij")
    nodes = np.stack([swing, boom, stick], -1)  # (S, K, B, 3)
    planar = nodes[0].reshape(-1, 3) * np.array([0.0, 1.0, 1.0])
    with jax.ensure_compile_time_eval():
        geometry = _arm_geometry(planar.astype(np.float32), nodes.astype(np.float32), env=env)
    points, centres, body = (np.asarray(a, np.float64) for a in geometry)
    _, radii = collision.covering_layout(env.arm)
    origin = np.asarray(env.arm.cab_origin)
    if not np.allclose(centres[..., 1], origin[1], atol=1e-5):
        raise InputError("path: the arm must swing in a vertical plane through the swing axis")
    return PathGrid(
        lower=lower,
        spacing=spacing,
        shape=shape,
        swing=axes[0],
        radial=points[..., 0] - origin[0],
        height=points[..., 2] - origin[2],
        sphere_radial=centres[..., 0] - origin[0],
        sphere_height=centres[..., 2] - origin[2],
        radii=radii.astype(np.float64),
        body_free=(body > config.margin).reshape(shape[0], -1),
    )


def _f32(x) -> jax.Array:
    return jnp.asarray(x, jnp.float32)


def _rock_blocked(grid: PathGrid, poses, env: Env, margin: float) -> jax.Array:
    """``(S, P)`` bool: the arm within ``margin`` of the rock (``collision.rock_clearance``).

    The rock's centre is seen in each row's vertical plane: ``u`` along it, ``v`` across it; a
    capsule's distance is its in-plane distance and ``v`` in quadrature.
    """
    d = poses.rock_centre - _f32(env.arm.cab_origin)
    bearing = jnp.arctan2(d[1], d[0]) - _f32(grid.swing)
    reach = jnp.sqrt(d[0] ** 2 + d[1] ** 2)
    u = (reach * jnp.cos(bearing))[:, None]
    across = jnp.square(reach * jnp.sin(bearing))[:, None]
    arm = env.arm
    blocked = None
    for a, b, radius in ((0, 1, arm.boom_radius), (1, 2, arm.stick_radius)):
        ar, az = _f32(grid.radial[:, a]), _f32(grid.height[:, a])
        dr, dz = grid.radial[:, b] - grid.radial[:, a], grid.height[:, b] - grid.height[:, a]
        t = jnp.clip(((u - ar) * dr + (d[2] - az) * dz) / _f32(dr * dr + dz * dz), 0.0, 1.0)
        gap2 = jnp.square(u - ar - t * dr) + jnp.square(d[2] - az - t * dz) + across
        near = gap2 < jnp.square(poses.rock_radius + radius + margin)
        blocked = near if blocked is None else blocked | near
    gap2 = jnp.square(u - grid.radial[:, 3]) + jnp.square(d[2] - grid.height[:, 3]) + across
    return blocked | (gap2 < jnp.square(poses.rock_radius + arm.bucket_radius + margin))


def _row_points(grid: PathGrid, env: Env, swing: jax.Array) -> jax.Array:
    """``(R, P, 4, 3)`` the arm's reference points at every pose of the rows of swing angles
    ``swing`` ``(R,)``: the arm's plane turned about the swing axis."""
    c, s = jnp.cos(swing)[:, None, None], jnp.sin(swing)[:, None, None]
    ox, oy, oz = env.arm.cab_origin
    radial, height = _f32(grid.radial), _f32(grid.height)
    return jnp.stack(
        [
            ox + c * radial,
            oy + s * radial,
            jnp.broadcast_to(oz + height, c.shape[:1] + height.shape),
        ],
        -1,
    )


def _truck_rows_blocked(grid: PathGrid, poses, env: Env, swing, margin: float) -> jax.Array:
    """``(R, P)`` bool on the rows of swing angles ``swing`` ``(R,)``: the arm within ``margin``
    of the truck's bed or cab (``collision.truck_clearance``)."""
    points = _row_points(grid, env, swing)
    return collision.truck_clearance(points, poses, env.arm, env.objects) <= margin


def _truck_window(grid: PathGrid, poses, env: Env, margin: float):
    """``(rows (TRUCK_ROWS,) int32, fits)``: the swing rows nearest the truck's bearing, and
    whether every row that can see the truck is among them.

    A part of the arm within ``margin`` of the truck lies, seen from above, in the rectangle
    around its boxes widened by the largest covering sphere and the margin (the covering
    spheres hold the arm's shape); a row's plane passes through that
    rectangle only within the angles its corners span from the swing axis (when the axis is
    outside it).
    """
    boxes = np.asarray([[np.subtract(c, h), np.add(c, h)] for c, h in env.objects.truck_boxes])
    widen = float(np.max(grid.radii)) + margin
    lo, hi = boxes[:, 0, :2].min(0) - widen, boxes[:, 1, :2].max(0) + widen
    corners = _f32([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
    c, s = jnp.cos(poses.truck_yaw), jnp.sin(poses.truck_yaw)
    rel = poses.truck_centre[:2] - _f32(env.arm.cab_origin[:2])
    axis = jnp.stack([c * -rel[0] + s * -rel[1], c * -rel[1] - s * -rel[0]])  # truck frame
    inside = jnp.all((axis > _f32(lo)) & (axis < _f32(hi)))
    cx = rel[0] + c * corners[:, 0] - s * corners[:, 1]
    cy = rel[1] + s * corners[:, 0] + c * corners[:, 1]
    centre = jnp.arctan2(rel[1], rel[0])
    spread = _wrap(jnp.arctan2(cy, cx) - centre)
    low, high = jnp.min(spread), jnp.max(spread)
    offset = _wrap(_f32(grid.swing) - centre)
    seen = (offset >= low) & (offset <= high)
    _, rows = jax.lax.top_k(-jnp.abs(_wrap(offset - (low + high) / 2)), TRUCK_ROWS)
    return rows, ~inside & (jnp.sum(seen) <= TRUCK_ROWS)


def _wrap(angle: jax.Array) -> jax.Array:
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


def _in_dump(grid: PathGrid, poses, env: Env, swing) -> jax.Array:
    """``(R, P)`` bool: the bucket's centre inside the dump area (``collision.dump_sdf < 0``),
    on the rows ``swing``."""
    c, s = jnp.cos(poses.truck_yaw), jnp.sin(poses.truck_yaw)
    (dx, dy, dz), half = env.objects.dump_centre, env.objects.dump_half
    ox = env.arm.cab_origin[0] - poses.truck_centre[0] - (c * dx - s * dy)
    oy = env.arm.cab_origin[1] - poses.truck_centre[1] - (s * dx + c * dy)
    radial = _f32(grid.radial[:, 3])
    bx, by = jnp.cos(swing - poses.truck_yaw)[:, None], jnp.sin(swing - poses.truck_yaw)[:, None]
    qx = jnp.abs(c * ox + s * oy + radial * bx) - half[0]
    qy = jnp.abs(c * oy - s * ox + radial * by) - half[1]
    qz = _f32(np.abs(grid.height[:, 3] + env.arm.cab_origin[2] - dz) - half[2])
    # Inside, box_sdf is the largest of these plus its 1e-6 floor.
    return jnp.maximum(jnp.maximum(qx, qy), qz) < -1e-6


def _truck_and_goal(grid: PathGrid, poses, env: Env, margin: float):
    """``(blocked, goal)``, ``(S, P)`` bool each: the truck within ``margin``, the bucket in the
    dump area; computed on the rows that see the truck (every row when they do not fit)."""
    swing = _f32(grid.swing)

    def rows_of(index):
        angles = swing[index]
        return _truck_rows_blocked(grid, poses, env, angles, margin), _in_dump(
            grid, poses, env, angles
        )

    def window(rows):
        # Each row from the window's results, or a row of False (the last) where it has none.
        where = jnp.full(swing.shape, TRUCK_ROWS).at[rows].set(jnp.arange(TRUCK_ROWS))
        none = jnp.zeros((1, grid.radial.shape[0]), bool)
        return tuple(jnp.concatenate([x, none])[where] for x in rows_of(rows))

    rows, fits = _truck_window(grid, poses, env, margin)
    every = lambda _: rows_of(jnp.arange(swing.shape[0]))
    return jax.lax.cond(fits, window, every, rows)


class _TerrainTable(NamedTuple):
    """The (boom, stick) poses whose clearance depends on the terrain, grouped by how many of
    their covering spheres it can bring within the margin (each group padded to its largest),
    host arrays.

    Attributes:
      radial, height: per group ``(L, U)`` metres, those spheres' centres: from the swing axis,
        and above the ground level.
      radius: per group ``(L, U)`` metres, their radii.
      place: ``(P,)`` int32, each pose's column in the groups' results, then one that is never
        blocked and one that always is.
    """

    radial: tuple[np.ndarray, ...]
    height: tuple[np.ndarray, ...]
    radius: tuple[np.ndarray, ...]
    place: np.ndarray


def _terrain_table(grid: PathGrid, env: Env, margin: float, cosine: float) -> _TerrainTable:
    """Which spheres of which poses a terrain can bring within the margin.

    Heights lie within ``±max_abs_height`` (``terrain.validate_dem``, ``generate_heightfield``).
    A sphere whose lowest point is more than the margin below that is always within it; one
    whose centre stands more than ``(radius + margin) / cosine`` above it is never, on a terrain
    whose cells' ``terrain.flatness`` is at least ``cosine`` (``terrain.ground_distance`` is
    then at least the gap times ``cosine``, and its reach term no smaller than the gap).
    """
    limit = env.config.terrain.max_abs_height
    height = grid.sphere_height + env.arm.cab_origin[2]  # (P, Q)
    reach = grid.radii + margin
    always = np.any(height - reach < -limit, axis=1)
    band = ((height - limit) * cosine < reach) & ~always[:, None]
    count = band.sum(1)
    groups, order = [], []
    for low, high in ((1, 2), (3, 4), (5, 8), (9, 16), (17, band.shape[1])):
        poses = np.nonzero((count >= low) & (count <= high))[0]
        if poses.size == 0:
            continue
        width = int(count[poses].max())
        spheres = np.stack([np.resize(np.nonzero(band[p])[0], width) for p in poses]).T
        groups.append(
            tuple(
                x[poses[None], spheres].astype(np.float32)
                for x in (grid.sphere_radial, height, np.broadcast_to(grid.radii, height.shape))
            )
        )
        order.append(poses)
    order = np.concatenate(order) if order else np.zeros(0, int)
    place = np.where(always, order.size + 1, order.size).astype(np.int32)
    place[order] = np.arange(order.size)
    radial, heights, radius = zip(*groups) if groups else ((), (), ())
    return _TerrainTable(radial, heights, radius, place)


def _table_blocked(grid, env, table: _TerrainTable, heights, flatness, margin) -> jax.Array:
    """``(S, P)`` bool: some sphere of ``table`` within ``margin`` of the terrain."""
    c, s = jnp.cos(_f32(grid.swing))[None, :, None], jnp.sin(_f32(grid.swing))[None, :, None]
    parts = []
    for radial, height, radius in zip(table.radial, table.height, table.radius):
        x = env.arm.cab_origin[0] + c * radial[:, None]  # (L, S, U)
        y = env.arm.cab_origin[1] + s * radial[:, None]
        z = jnp.broadcast_to(height[:, None], x.shape)
        ground = terrain.ground_distance(heights, flatness, x, y, z, env.config.terrain)
        parts.append(jnp.any(ground - radius[:, None] <= margin, axis=0))
    rows = grid.shape[0]
    ends = jnp.stack([jnp.zeros(rows, bool), jnp.ones(rows, bool)], -1)
    return jnp.concatenate([*parts, ends], -1)[:, table.place]


def _terrain_blocked(grid: PathGrid, env: Env, heights: jax.Array, margin: float) -> jax.Array:
    """``(S, P)`` bool: the arm within ``margin`` of the terrain (``collision.terrain_clearance``:
    its covering spheres' bound), checking the spheres that a terrain of its steepest cell's
    cosine can reach: those of the largest of :data:`TERRAIN_COSINES` it keeps to, or every
    sphere on a terrain steeper than all of them."""
    flatness = terrain.flatness(heights, env.config.terrain)
    steepest = jnp.min(flatness).astype(jnp.float32)
    levels = (*TERRAIN_COSINES, 0.0)
    # The first level the terrain keeps to (the levels fall; every terrain keeps to 0).
    level = sum((steepest < c * terrain.FLATNESS_STEPS).astype(jnp.int32) for c in TERRAIN_COSINES)

    def check(cosine):
        table = _terrain_table(grid, env, margin, cosine)
        return lambda: _table_blocked(grid, env, table, heights, flatness, margin)

    return jax.lax.switch(level, [check(c) for c in levels])


def free_and_goal(grid: PathGrid, env: Env, scenario, heights, margin: float):
    """``(free, goal)``, ``(S, P)`` bool each, in :class:`PathGrid`'s order of poses."""
    poses = env.poses(scenario, 0.0)
    rock = _rock_blocked(grid, poses, env, margin)
    truck, goal = _truck_and_goal(grid, poses, env, margin)
    free = ~(rock | truck | _terrain_blocked(grid, env, heights, margin)) & grid.body_free
    return free, goal & free


def free_space(env: Env, scenario, heights: jax.Array, config: PathConfig = PathConfig()):
    """The grid's free nodes and goal nodes of one scenario (vmap for batches).

    Args:
      env: the environment (geometry, terrain settings).
      scenario: the episode's ``Scenarios`` (single); its rock and truck at time 0 (they do not
        move).
      heights: ``(rows, cols)`` its terrain (``env.terrain_heights``).
      config: the grid and the margin.

    Returns:
      ``(free, goal)``, ``(S, B, K)`` bool each (swing, boom, stick).
    """
    grid = path_grid(env, config)
    s, b, k = grid.shape
    masks = free_and_goal(grid, env, scenario, heights, config.margin)
    return tuple(jnp.swapaxes(m.reshape(s, k, b), 1, 2) for m in masks)
