"""Brute-force references for the tests: distances computed the slow, obvious way."""

import mujoco
import numpy as np

from excavator_jax.sim import collision
from excavator_jax.sim.collision import BODY_CAB_FROM, BODY_TRACKS_FROM, BOOM_SPHERES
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


def arm_spheres(env, q):
    """Centres ``(S, 3)`` and radii ``(S,)`` of the arm's spheres, from MuJoCo's site positions."""
    model, data = kinematics(env, q)
    site = {n: data.site_xpos[model.site(n).id] for n in ARM_SITES}
    boom = np.linspace(site["boom_base"], site["stick_base"], BOOM_SPHERES)
    stick = np.linspace(site["stick_base"], site["stick_tip"], collision.STICK_SPHERES)
    centres = np.concatenate([boom, stick, site["bucket"][None]])
    radii = np.concatenate(
        [
            np.full(BOOM_SPHERES, model.geom("boom").size[0]),
            np.full(collision.STICK_SPHERES, model.geom("stick").size[0]),
            [model.geom("bucket").size[0]],
        ]
    )
    return centres, radii


def brute_body_clearance(env, q):
    """The arm's clearance from the tracks and the cab through MuJoCo's own kinematics."""
    model, data = kinematics(env, q)
    centres, radii = arm_spheres(env, q)

    def geom_distance(name, first):
        g = model.geom(name).id
        d = box_distance(
            centres[first:],
            data.geom_xpos[g],
            data.geom_xmat[g].reshape(3, 3),
            model.geom(name).size,
        )
        return np.min(d - radii[first:])

    return min(geom_distance("tracks", BODY_TRACKS_FROM), geom_distance("cab_body", BODY_CAB_FROM))


def _yaw(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _truck_frame_box(env, scenario, centre, half):
    rotation = _yaw(float(scenario.truck_yaw))
    origin = np.append(np.asarray(scenario.truck_xy, float), 0.0)
    return origin + rotation @ np.asarray(centre), rotation, np.asarray(half)


def brute_truck_clearance(env, q, scenario):
    """The arm's clearance from the truck's bed and cab (the truck's geoms, yawed and placed)."""
    centres, radii = arm_spheres(env, q)
    model = env.mj_model
    out = []
    for name in ("truck_bed", "truck_cab"):
        box = _truck_frame_box(env, scenario, model.geom(name).pos, model.geom(name).size)
        out.append(np.min(box_distance(centres, *box) - radii))
    return min(out)


def brute_dump_distance(env, q, scenario):
    """The bucket centre's signed distance to the dump area (the MJCF site, yawed and placed)."""
    model, data = kinematics(env, q)
    bucket = data.site_xpos[model.site("bucket").id]
    site = model.site("dump_area")
    box = _truck_frame_box(env, scenario, site.pos, site.size)
    return float(box_distance(bucket[None], *box)[0])
