"""Closed-form distances between primitive shapes: points, segments and axis-aligned boxes.

The collision checks (``collision``) move the arm's reference points into each collider's frame
and call these. Points and segments come as ``(x, y, z)`` tuples of ``(...)`` arrays, not as one
``(..., 3)`` array, and the small loops (over the candidates of a minimum, the pairs of lines)
are unrolled into elementwise operations on those arrays: a short last axis defeats the CPU
compiler's vectorisation (experiments/profile_expert.py measures the layouts on the planner's
poses). Every function is pure, broadcasts over leading axes and is differentiable almost
everywhere.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from excavator_jax.core.host import entry_point

#: A stand-in for infinity in the closed-form minima (finite, so that products with 0 are 0).
_BIG = 1e9


@entry_point()
def segment_point_distance(a, b, p) -> jax.Array:
    """Distance from points ``p`` to the segments ``a``–``b``, each an ``(x, y, z)`` tuple of
    ``(...)`` arrays, metres."""
    ab = [bi - ai for ai, bi in zip(a, b)]
    ap = [pi - ai for ai, pi in zip(a, p)]
    length2 = sum(d * d for d in ab)
    t = jnp.clip(sum(d * e for d, e in zip(ab, ap)) / (length2 + 1e-9), 0.0, 1.0)
    return jnp.sqrt(sum(jnp.square(e - t * d) for d, e in zip(ab, ap)) + 1e-12)


def _halves(half) -> tuple:
    """The three half sizes: numbers as Python floats (weakly typed: they take the points'
    precision), arrays (one box per point) as they are."""
    return tuple(h if isinstance(h, jax.Array) else float(h) for h in half)


def _excess(p, h):
    """How far ``p`` lies beyond ``[-h, h]`` (signed; 0 within)."""
    return p - jnp.clip(p, -h, h)


def point_box_sdf(x, y, z, half) -> jax.Array:
    """Signed distance of points ``x, y, z`` (box frame) to the box of half sizes ``half``
    (three floats, or three arrays that broadcast with the points: one box per point)."""
    qx, qy, qz = (jnp.abs(v) - h for v, h in zip((x, y, z), _halves(half)))
    outside = jnp.sqrt(
        jnp.square(jnp.maximum(qx, 0.0))
        + jnp.square(jnp.maximum(qy, 0.0))
        + jnp.square(jnp.maximum(qz, 0.0))
        + 1e-12
    )
    return outside + jnp.minimum(jnp.maximum(jnp.maximum(qx, qy), qz), 0.0)


def segment_box_sdf(a, b, half) -> jax.Array:
    """The smallest signed distance to a box along segments: ``min_t sdf(a + t (b - a))``.

    The box is axis-aligned and centred at the origin; a capsule of axis ``a``–``b`` and radius
    ``R`` has clearance ``segment_box_sdf(a, b, half) - R`` from it. Exact, in closed form:

    * outside the box, the squared distance ``g(t) = Σᵢ eᵢ(t)²`` (``eᵢ`` how far coordinate ``i``
      lies beyond ``±halfᵢ``) is convex and piecewise quadratic in ``t``; its derivative is
      nondecreasing and linear between the (at most 6) breakpoints where a coordinate crosses
      ``±halfᵢ``. Among the ends and the breakpoints, the derivative changes sign between the
      largest one where it is ≤ 0 and the smallest one where it is ≥ 0, and is linear between
      them: its zero there is the minimiser.
    * inside, the signed distance is ``max_k lₖ(t)`` over six lines ``±pᵢ(t) - halfᵢ``, convex
      and piecewise linear; its minimum over ``[0, 1]`` is the largest, over the pairs of one
      rising and one falling line, of the smallest maximum of the pair (a linear program in one
      variable is decided by two of its constraints).

    The minimiser is held fixed for the gradient (the envelope theorem: the minimum's gradient is
    the gradient of the distance there), so gradients are those of the exact minimum almost
    everywhere.

    Args:
      a, b: ``(x, y, z)`` tuples of ``(...)`` arrays, the segments' ends in the box's frame.
      half: the box's three half sizes, metres: floats, or arrays that broadcast with the
        segments' ends (one box per segment: many pairs in one call, ``collision``'s checks).

    Returns:
      ``(...)`` metres, negative where the segment enters the box.
    """
    half = _halves(half)
    v = [bi - ai for ai, bi in zip(a, b)]
    zero = jnp.zeros(jnp.broadcast_shapes(*(vi.shape for vi in v)), v[0].dtype)
    candidates = [zero, zero + 1.0]
    for ai, vi, h in zip(a, v, half):
        inverse = vi / (vi * vi + 1e-12)  # 1 / v, and 0 where the segment keeps this coordinate
        candidates += [
            jnp.clip((h - ai) * inverse, 0.0, 1.0),
            jnp.clip((-h - ai) * inverse, 0.0, 1.0),
        ]
    lo, hi, slope_lo, slope_hi = zero, zero + 1.0, zero - _BIG, zero + _BIG
    for t in candidates:
        slope = sum(vi * _excess(ai + t * vi, h) for ai, vi, h in zip(a, v, half))  # g'(t) / 2
        falling, rising = slope <= 0.0, slope >= 0.0
        lo = jnp.where(falling, jnp.maximum(lo, t), lo)
        slope_lo = jnp.where(falling, jnp.maximum(slope_lo, slope), slope_lo)
        hi = jnp.where(rising, jnp.minimum(hi, t), hi)
        slope_hi = jnp.where(rising, jnp.minimum(slope_hi, slope), slope_hi)
    span = slope_hi - slope_lo
    t = jnp.where(span > 0.0, lo - slope_lo * (hi - lo) / jnp.where(span > 0.0, span, 1.0), lo)
    t = jax.lax.stop_gradient(jnp.clip(t, 0.0, 1.0))
    outside = jnp.sqrt(
        sum(jnp.square(_excess(ai + t * vi, h)) for ai, vi, h in zip(a, v, half)) + 1e-12
    )
    # Inside: the rising line of coordinate i is sᵢ pᵢ(t) - halfᵢ (sᵢ the sign of its motion),
    # the falling one -sᵢ pᵢ(t) - halfᵢ. A rising line r + σ t and a falling one f - φ t have the
    # smallest maximum over [0, 1] at their crossing, r + σ (f - r) / (σ + φ), or at an end (r at
    # t = 0, f - φ at t = 1), whichever is largest; a coordinate's own pair crosses at -halfᵢ.
    sign = [jnp.where(vi >= 0.0, 1.0, -1.0) for vi in v]
    speed = [jnp.abs(vi) for vi in v]
    rise = [si * ai - h for si, ai, h in zip(sign, a, half)]
    fall = [-si * ai - h for si, ai, h in zip(sign, a, half)]
    terms = (
        rise + [f - sf for f, sf in zip(fall, speed)] + [zero - functools.reduce(jnp.minimum, half)]
    )
    for i, j in ((0, 1), (0, 2), (1, 2)):
        # As r + σ (f - r) / (σ + φ): the value at t = 0 where neither line moves.
        inverse = 1.0 / (speed[i] + speed[j] + 1e-12)
        terms.append(rise[i] + speed[i] * inverse * (fall[j] - rise[i]))
        terms.append(rise[j] + speed[j] * inverse * (fall[i] - rise[j]))
    depth = functools.reduce(jnp.maximum, terms)
    return outside + jnp.minimum(depth, 0.0)
