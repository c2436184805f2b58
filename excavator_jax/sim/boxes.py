"""The arm against boxes: every capsule-box and bucket-box pair of many boxes in one call.

``collision``'s box colliders (the rover, the truck's bed and cab, the machine's tracks and cab)
each see the arm's 4 reference points in their own frame (:func:`in_frame`) and check some of
its parts (:data:`ARM_PARTS`) against their half sizes: a :class:`BoxCheck`.
:func:`box_checks_clearance` runs any number of checks at once, their capsules through one call
of ``distance.segment_box_sdf`` and their buckets through one of ``distance.point_box_sdf``,
stacked along a leading axis of pairs. A call per pair would hold one copy of the closed form
per pair in every program that checks the boxes: the environment's step, its reset, the
pools, the lookahead. Stacked, the clearances are a quarter of the operations
(``docs/performance.md``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.sim import distance
from excavator_jax.sim.scene import ArmGeometry

#: The arm's collision shapes, the MJCF's geoms: the boom's and the stick's capsules (axes from
#: the boom pivot to the stick pivot and on to the stick tip) and the bucket's sphere.
ARM_PARTS: tuple[str, ...] = ("boom", "stick", "bucket")


# The checks keep the x, y and z of points as separate arrays (``(...)`` or ``(..., K)`` each)
# rather than one ``(..., K, 3)``, and their minima as chains of elementwise minima rather than
# reductions over a short last axis: either defeats the CPU compiler's vectorisation
# (``distance``'s docstring; experiments/profile_expert.py measures the layouts).


def in_frame(points: jax.Array, centre: jax.Array, cos: jax.Array, sin: jax.Array):
    """The x, y, z, each ``(..., K)``, of ``(..., K, 3)`` points in the frame at ``centre``
    ``(..., 3)`` turned about z by the angle whose cosine and sine are ``cos``, ``sin``."""
    d = points - centre[..., None, :]
    return (*turn(d[..., 0], d[..., 1], cos[..., None], sin[..., None]), d[..., 2])


def turn(x, y, c, s):
    """``x, y`` seen from a frame turned about z by the angle of cosine ``c`` and sine ``s``."""
    return c * x + s * y, c * y - s * x


def points_of(local) -> list[tuple[jax.Array, jax.Array, jax.Array]]:
    """The 4 reference points ``(x, y, z)`` from their coordinates ``(..., 4)`` each."""
    x, y, z = local
    return [(x[..., i], y[..., i], z[..., i]) for i in range(4)]


class BoxCheck(NamedTuple):
    """One box to check the arm against, seen from the box's frame.

    Attributes:
      local: the x, y, z (``(..., 4)`` each) of the 4 reference points in the box's frame.
      half: the box's half sizes (floats), metres.
      parts: the parts checked (of :data:`ARM_PARTS`).
      boom_from: the boom's capsule is checked from this fraction of its length on.
    """

    local: tuple[jax.Array, jax.Array, jax.Array]
    half: tuple[float, float, float]
    parts: tuple[str, ...] = ARM_PARTS
    boom_from: float = 0.0


def _stacked(rows: list[tuple[jax.Array, ...]]) -> tuple[jax.Array, ...]:
    """Rows of equal-length tuples of arrays, each position stacked along a new leading axis
    (the arrays broadcast to one shape first)."""
    shape = jnp.broadcast_shapes(*(x.shape for row in rows for x in row))
    return tuple(jnp.stack([jnp.broadcast_to(x, shape) for x in xs]) for xs in zip(*rows))


def _column(values, like: jax.Array) -> jax.Array:
    """Numbers ``(P,)`` as an array of ``like``'s dtype shaped ``(P, 1, ..., 1)`` against
    ``like``'s ``(P, ...)`` (rounded once to that precision, as a Python float would be)."""
    values = np.asarray(values, np.float64).reshape((-1,) + (1,) * (like.ndim - 1))
    return jnp.asarray(values.astype(like.dtype))


def box_checks_clearance(checks: list[BoxCheck], arm: ArmGeometry) -> list[jax.Array]:
    """Each check's smallest clearance ``(...)`` of its parts from its box, metres (negative:
    penetration).

    The capsules of every check go through one :func:`distance.segment_box_sdf` and the buckets
    through one :func:`distance.point_box_sdf`, stacked along a leading axis of pairs with each
    pair's half sizes: the same elementwise arithmetic as a call per pair, in a fraction of the
    operations. The values equal a call per pair's to float32 rounding: compiled into another
    program, the stacked call may be fused differently and round a last bit differently.
    """
    segments, buckets = [], []  # (check, radius, a, b, half) and (check, radius, point, half)
    for k, check in enumerate(checks):
        base, elbow, tip, bucket = points_of(check.local)
        if "boom" in check.parts:
            t = check.boom_from
            foot = base if t == 0.0 else tuple(p + t * (q - p) for p, q in zip(base, elbow))
            segments.append((k, arm.boom_radius, foot, elbow, check.half))
        if "stick" in check.parts:
            segments.append((k, arm.stick_radius, elbow, tip, check.half))
        if "bucket" in check.parts:
            buckets.append((k, arm.bucket_radius, bucket, check.half))
    found = [[] for _ in checks]
    if segments:
        a = _stacked([row[2] for row in segments])
        b = _stacked([row[3] for row in segments])
        half = tuple(_column([row[4][i] for row in segments], a[0]) for i in range(3))
        sdf = distance.segment_box_sdf(a, b, half) - _column([row[1] for row in segments], a[0])
        for i, row in enumerate(segments):
            found[row[0]].append(sdf[i])
    if buckets:
        x = _stacked([row[2] for row in buckets])
        half = tuple(_column([row[3][i] for row in buckets], x[0]) for i in range(3))
        sdf = distance.point_box_sdf(*x, half) - _column([row[1] for row in buckets], x[0])
        for i, row in enumerate(buckets):
            found[row[0]].append(sdf[i])
    return [functools.reduce(jnp.minimum, values) for values in found]
