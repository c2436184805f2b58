"""The dump area's distance along the free path: a navigation function over the arm's joint space.

The dump area's other distances (``features``: Euclidean, time to arrival along a straight
extrapolation) are blind to what lies between the bucket and the dump area, so the sum of a
reward's potentials can have a local minimum beside the rock or the truck. This one is measured
along the shortest collision-free way, as the arm moves: one joint at a time, at the commanded
joint speeds (``env.velocities``), through the free nodes of a grid of the joint space
(``irl.free_space``). From every node that can reach the dump area some action's neighbour is
closer, so a greedy agent on it has no pocket to stall in.

**The search.** With every cell of the grid the same number of decisions long, the shortest
time between two nodes is the number of cells on the shortest 6-connected path times
``cell_decisions``: a breadth-first search from the goals, not a weighted one. The free and the
reached nodes are bit masks over the stick's nodes (one ``uint32`` per (swing, boom) pair, laid
flat), so one step of the search, a dilation of the reached set into the free set, is a dozen
word operations per pair; the step at which each node is reached, its distance in cells, is
kept in bit planes. It runs until no node is added.

**The field** is ``(S, B, K)`` ``uint8``: the distance in cells, :data:`UNREACHED` (255) where a
node is not free or cannot reach the dump area. :func:`path_distance` reads it at any pose, in
decisions: trilinear between the 8 nodes around the pose, a node of no distance counting
:data:`BLOCKED_STEP` cells more than the nearest of them that has one; a pose none of whose
nodes has a distance is *off the field* and reads exactly ``PathConfig.unreachable`` (finite, so
that ``gamma ** d`` stays a number; :func:`off_field`).
``experiments/path_bar.py`` measures its cost and a greedy agent on it. The public functions are
jitted, the environment and the configuration static.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core.host import entry_point
from excavator_jax.irl.free_space import PathConfig, free_and_goal, grid_axes, path_grid
from excavator_jax.sim.env import NUM_ACTIONS, Env, hold_action

__all__ = [
    "UNREACHED",
    "PathConfig",
    "action_path_distances",
    "off_field",
    "path_distance",
    "path_field",
    "path_fields",
]

#: The field's code of a node that is not free or cannot reach the dump area.
UNREACHED = 255

#: Cells a node of no distance counts beyond the nearest node around the same pose that has one:
#: chosen between 1 and 3 on 2,000 LHS episodes of seed 7 (``docs/path.md``), where the greedy
#: agents fitted with 3 time out in 0.15 % of episodes against 2 % with 1 (with 1, an arm near
#: the ground reads little rise in the field's margin and skims along it until the mask stops
#: every way down).
BLOCKED_STEP = 3.0

#: The share of a pose's trilinear weight below which its corners that reach the dump area do
#: not count (float rounding at a node of no distance): the pose is off the field.
_NEGLIGIBLE = 1e-3

#: Bit planes of a node's distance in cells: distances up to ``UNREACHED - 1``.
_PLANES = 8


def _f32(x) -> jax.Array:
    return jnp.asarray(x, jnp.float32)


def _pack(mask: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """``(S, P)`` bool (``free_space.PathGrid``'s order of poses) to ``(S * B,)`` ``uint32``
    words, bit ``k`` for stick node ``k``."""
    s, b, k = shape
    mask = mask.reshape(s, k, b)
    words = jnp.zeros((s, b), jnp.uint32)
    for i in range(k):
        words = words | (mask[:, i].astype(jnp.uint32) << jnp.uint32(i))
    return words.reshape(-1)


def _moved(x: jax.Array, by: int) -> jax.Array:
    """The words ``x`` moved ``by`` places along their flat axis, zeros moved in."""
    zeros = jnp.zeros(abs(by), x.dtype)
    return jnp.concatenate([zeros, x[:-by]]) if by > 0 else jnp.concatenate([x[-by:], zeros])


class _Search(NamedTuple):
    """The carry of the breadth-first search: ``(S * B,)`` ``uint32`` bit masks."""

    reached: jax.Array
    new: jax.Array  # reached at the last step
    planes: jax.Array  # (_PLANES, S * B): bit p of each node's step
    step: jax.Array  # () int32


def _search(free: jax.Array, goal: jax.Array, boom_nodes: int) -> _Search:
    """Breadth-first from the goal nodes through the free ones (:func:`_pack`'s masks).

    A word's neighbours along the boom are the words beside it within its swing row
    (``boom_nodes`` words), along the swing the words ``boom_nodes`` away; along the stick, its
    bits beside each other.
    """
    column = np.arange(free.shape[0]) % boom_nodes
    ones = np.uint32(0xFFFFFFFF)
    after_first = jnp.asarray(np.where(column > 0, ones, 0).astype(np.uint32))
    before_last = jnp.asarray(np.where(column < boom_nodes - 1, ones, 0).astype(np.uint32))
    one = jnp.uint32(1)

    def grow(c: _Search) -> _Search:
        r = c.reached
        around = (r << one) | (r >> one) | _moved(r, boom_nodes) | _moved(r, -boom_nodes)
        around = around | (_moved(r, 1) & after_first) | (_moved(r, -1) & before_last)
        new = around & free & ~r
        step = c.step + 1
        bits = jnp.uint32(0) - ((step >> jnp.arange(_PLANES)) & 1).astype(jnp.uint32)
        return _Search(r | new, new, c.planes | (new[None] & bits[:, None]), step)

    def more(c: _Search):
        return jnp.any(c.new > 0) & (c.step < UNREACHED - 1)

    start = goal & free
    planes = jnp.zeros((_PLANES,) + free.shape, jnp.uint32)
    return jax.lax.while_loop(more, grow, _Search(start, start, planes, jnp.zeros((), jnp.int32)))


def _decode(search: _Search, shape: tuple[int, ...]) -> jax.Array:
    """``(S, B, K)`` ``uint8``: each node's step, :data:`UNREACHED` where it was not reached."""
    k = jnp.arange(shape[-1], dtype=jnp.uint32)
    bits = (search.planes[..., None] >> k) & jnp.uint32(1)  # (_PLANES, S * B, K)
    weight = jnp.left_shift(jnp.uint32(1), jnp.arange(_PLANES, dtype=jnp.uint32))
    code = jnp.sum(bits * weight[:, None, None], 0)
    reached = ((search.reached[:, None] >> k) & jnp.uint32(1)) > 0
    return jnp.where(reached, code, UNREACHED).astype(jnp.uint8).reshape(shape)


@entry_point("env", "config")
def path_field(env: Env, scenario, heights: jax.Array, config: PathConfig = PathConfig()):
    """The field of one scenario (vmap for batches; :func:`path_fields` for many at once).

    Returns:
      ``(S, B, K)`` ``uint8``: each node's distance to the dump area in cells of
      ``config.cell_decisions`` decisions, :data:`UNREACHED` where it has none.
    """
    grid = path_grid(env, config)
    masks = free_and_goal(grid, env, scenario, heights, config.margin)
    # Kept whole before packing: fused into the packing's slices, XLA would compute them again.
    free, goal = jax.lax.optimization_barrier(masks)
    shape = grid.shape
    return _decode(_search(_pack(free, shape), _pack(goal, shape), shape[1]), shape)


@entry_point("env", "config")
def path_fields(env: Env, scenarios, heights: jax.Array, config: PathConfig = PathConfig()):
    """The fields of a batch of scenarios, ``(N, S, B, K)`` ``uint8``: one scenario after the
    other (``lax.map``), so that each one's grids stay in the CPU's caches (vectorised over
    scenarios, a search is slower per scenario than alone: each step is a few thousand words).

    Args:
      scenarios: ``(N,)`` ``Scenarios``; heights: ``(N, rows, cols)`` their terrains.
    """
    return jax.lax.map(lambda x: path_field(env, x[0], x[1], config), (scenarios, heights))


@entry_point("env", "config")
def path_distance(env: Env, field: jax.Array, qpos: jax.Array, config: PathConfig = PathConfig()):
    """The path distance of poses, decisions: the field read by trilinear interpolation.

    Of the 8 nodes around a pose, one of no distance counts :data:`BLOCKED_STEP` cells more than
    the nearest of those that have one: beside an obstacle's nodes a pose reads the time along
    the way its free neighbours offer, rising towards the obstacle. (Counting the blocked
    nodes as far would raise a wall of hundreds of decisions a cell wide around every obstacle,
    along which the demonstrators, who keep the mask's smaller margin, walk.) A pose whose nodes
    with a distance carry less than a thousandth of its weight is off the field and reads
    ``config.unreachable`` exactly. Poses beyond the outer nodes (within a decision of a joint's
    end) read the outer nodes.

    Args:
      field: ``(S, B, K)`` ``uint8`` (:func:`path_field`).
      qpos: ``(..., 3)`` joint angles, radians.

    Returns:
      ``(...)`` float32, decisions.
    """
    lower, spacing, shape = grid_axes(env, config)
    size = _f32(shape) - 1.0
    u = jnp.clip((qpos - _f32(lower)) / _f32(spacing), 0.0, size)
    base = jnp.minimum(jnp.floor(u), size - 1.0)
    frac = u - base
    base = base.astype(jnp.int32)
    flat = field.reshape(-1)
    cell = jnp.float32(config.cell_decisions)
    stride = jnp.asarray([shape[1] * shape[2], shape[2], 1], jnp.int32)

    codes = [
        flat[jnp.sum((base + np.asarray(corner, np.int32)) * stride, -1)]
        for corner in np.ndindex(2, 2, 2)
    ]
    weights = [
        jnp.prod(jnp.where(np.asarray(corner, bool), frac, 1.0 - frac), -1)
        for corner in np.ndindex(2, 2, 2)
    ]
    nearest = functools.reduce(jnp.minimum, codes).astype(jnp.float32)  # UNREACHED: none
    total, reached = 0.0, 0.0
    for code, weight in zip(codes, weights):
        blocked = code == UNREACHED
        value = jnp.where(blocked, nearest + BLOCKED_STEP, code.astype(jnp.float32))
        total = total + weight * value
        reached = reached + jnp.where(blocked, 0.0, weight)
    off = reached < _NEGLIGIBLE
    return jnp.where(off, jnp.float32(config.unreachable), total * cell)


@entry_point("env", "config")
def action_path_distances(
    env: Env, field: jax.Array, qpos: jax.Array, config: PathConfig = PathConfig()
) -> jax.Array:
    """``(NUM_ACTIONS,)`` decisions: each action's path distance, read where holding it
    ``config.step`` decisions leads from ``qpos`` ``(3,)`` (``env.hold_action``)."""
    q, _ = hold_action(env, qpos, jnp.arange(NUM_ACTIONS), config.step)
    return path_distance(env, field, q, config)


def off_field(distances, config: PathConfig = PathConfig()):
    """Where path distances were read off the field (``== config.unreachable``), bool."""
    return np.asarray(distances) >= config.unreachable
