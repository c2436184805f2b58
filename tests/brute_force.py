"""Brute-force references for the tests: distances computed the slow, obvious way."""

import mujoco
import numpy as np

from excavator_jax.sim.collision import ARM_PARTS, BODY_CAB_FROM, BODY_TRACKS_FROM
from excavator_jax.sim.scene import ARM_SITES


def box_distance(p, centre, rotation, half):
    """Signed distance from points ``(n, 3)`` to a box (world centre, 3x3 rotation), by clamping."""
    local = (p - centre) @ rotation  # world -> box frame
    closest = np.clip(local, -half, half)
    outside = np.linalg.norm(local - closest, axis=-1)
    inside = np.min(half - np.abs(local), axis=-1)
    return np.where(outside > 0, outside, -inside)


def kinematics(env, q):
    """MuJoCo's own forward kinematics at joint angles ``q``: ``(model, data)``."""
    model = env.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    return model, data


def arm_parts(env, q):
    """The arm's parts as ``{name: (a, b, radius)}``: each capsule's axis ends (the bucket's
    sphere: ``a == b``), world frame, from MuJoCo's site positions."""
    model, data = kinematics(env, q)
    site = {n: data.site_xpos[model.site(n).id].copy() for n in ARM_SITES}
    size = lambda name: float(model.geom(name).size[0])
    return {
        "boom": (site["boom_base"], site["stick_base"], size("boom")),
        "stick": (site["stick_base"], site["stick_tip"], size("stick")),
        "bucket": (site["bucket"], site["bucket"], size("bucket")),
    }


def segment_box_distance(a, b, centre, rotation, half, samples=65, steps=40):
    """The smallest signed distance to a box along the segment ``a``–``b``: the best of evenly
    spaced samples, refined by ternary search between its neighbours (the box's signed distance
    is convex along a segment)."""
    f = lambda t: box_distance(a + np.outer(t, b - a), centre, rotation, half)
    ts = np.linspace(0.0, 1.0, samples)
    i = int(np.argmin(f(ts)))
    lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, samples - 1)]
    for _ in range(steps):
        m = np.array([lo + (hi - lo) / 3, hi - (hi - lo) / 3])
        f1, f2 = f(m)
        lo, hi = (m[0], hi) if f1 > f2 else (lo, m[1])
    return float(min(f(ts).min(), f(np.array([(lo + hi) / 2]))[0]))


def parts_box_clearance(parts, box, names=ARM_PARTS, boom_from=0.0):
    """Smallest clearance of the named parts from a box ``(centre, rotation, half)``."""
    out = []
    for name in names:
        a, b, radius = parts[name]
        if name == "boom":
            a = a + boom_from * (b - a)
        out.append(segment_box_distance(a, b, *box) - radius)
    return min(out)


def brute_body_clearance(env, q):
    """The arm's clearance from the tracks and the cab through MuJoCo's own kinematics."""
    model, data = kinematics(env, q)
    parts = arm_parts(env, q)

    def box(name):
        g = model.geom(name).id
        return data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), model.geom(name).size

    return min(
        parts_box_clearance(parts, box("tracks"), boom_from=BODY_TRACKS_FROM),
        parts_box_clearance(parts, box("cab_body"), ARM_PARTS[BODY_CAB_FROM:]),
    )


def _yaw(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _truck_frame_box(env, scenario, centre, half):
    rotation = _yaw(float(scenario.truck_yaw))
    origin = np.append(np.asarray(scenario.truck_xy, float), 0.0)
    return origin + rotation @ np.asarray(centre), rotation, np.asarray(half)


def brute_truck_clearance(env, q, scenario):
    """The arm's clearance from the truck's bed and cab (the truck's geoms, yawed and placed)."""
    parts = arm_parts(env, q)
    model = env.mj_model
    return min(
        parts_box_clearance(
            parts, _truck_frame_box(env, scenario, model.geom(name).pos, model.geom(name).size)
        )
        for name in ("truck_bed", "truck_cab")
    )


def brute_dump_distance(env, q, scenario):
    """The bucket centre's signed distance to the dump area (the MJCF site, yawed and placed)."""
    model, data = kinematics(env, q)
    bucket = data.site_xpos[model.site("bucket").id]
    site = model.site("dump_area")
    box = _truck_frame_box(env, scenario, site.pos, site.size)
    return float(box_distance(bucket[None], *box)[0])
