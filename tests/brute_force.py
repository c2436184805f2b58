"""Brute-force references for the tests: distances computed the slow, obvious way."""

import mujoco
import numpy as np

import excavator_jax as ex
from excavator_jax import collision
from excavator_jax.collision import BODY_CAB_FROM, BODY_TRACKS_FROM, BOOM_SPHERES


def box_distance(p, centre, rotation, half):
    """Signed distance from points ``(n, 3)`` to a box (world centre, 3x3 rotation), by clamping."""
    local = (p - centre) @ rotation  # world -> box frame
    closest = np.clip(local, -half, half)
    outside = np.linalg.norm(local - closest, axis=-1)
    inside = np.min(half - np.abs(local), axis=-1)
    return np.where(outside > 0, outside, -inside)


def brute_body_clearance(env, q):
    """The arm's clearance from the tracks and the cab through MuJoCo's own kinematics."""
    model = env.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    site = {n: data.site_xpos[model.site(n).id] for n in ex.scene.ARM_SITES}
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
