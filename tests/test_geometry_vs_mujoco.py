"""The library's clearances against MuJoCo's own distances between the MJCF's geoms.

Each sampled scenario's colliders are placed into the MJCF (the rock's radius, the mocap poses at
the instant the rover passes closest, the heightfield), and the arm is put at sampled poses:
random ones facing the rock, the truck or the rover, ones bisected along the segment between two
of them to a contact (MuJoCo's distance zero), and ones just above the ground (the boom raised
from a contact to the zero crossing, then a little more). ``mujoco.mj_geomDistance`` between the
arm's geoms (``boom``, ``stick``, ``bucket``) and each collider's geoms is compared with
``collision.arm_clearances``:

* the rock, the rover, the truck and the machine's body are exact: equal to MuJoCo's within
  :data:`EXACT` wherever MuJoCo says apart, and never above it (inside a box MuJoCo's
  penetration depth is the capsule's, the library's the axis's deepest point's, no deeper);
* the terrain is a lower bound: never above MuJoCo's distance beyond the accuracy of MuJoCo's
  convex solver on the heightfield's prisms (:data:`SOLVER`), and where MuJoCo says apart by less
  than the mask's margin, within ``collision.TERRAIN_TOLERANCE`` of it.

MuJoCo 4.0.1's sphere–heightfield distance returns wrong, large values when ``distmax`` is large
or the sphere's centre lies below the surface: the heightfield pairs are queried with the small
:data:`DISTMAX` and compared only where MuJoCo finds them within it, which is where contact is
decided.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.sim import collision, terrain
from excavator_jax.sim.collision import ARM_PARTS, BODY_CAB_FROM, BODY_TRACKS_FROM, COLLIDERS
from excavator_jax.sim.scene import asset_path

#: Metres: the exact colliders agree with MuJoCo within this (float32 against float64).
EXACT = 1e-4
#: Metres: MuJoCo's convex solver on the heightfield's prisms is this accurate.
SOLVER = 2e-3
#: Metres: ``distmax`` of the heightfield queries (see the module's docstring).
DISTMAX = 0.5

TERRAIN = COLLIDERS.index("terrain")
#: The boom's stretch the tracks are checked against, a geom added to the boom for the test.
BOOM_BEYOND = "boom_beyond_foot"

#: Collider -> the (arm geom, collider geom) pairs whose smallest distance is its clearance.
PAIRS = {
    "rock": [(g, "rock") for g in ARM_PARTS],
    "rover": [(g, "rover") for g in ARM_PARTS],
    "truck": [(g, t) for g in ARM_PARTS for t in ("truck_bed", "truck_cab")],
    "terrain": [(g, "terrain") for g in ARM_PARTS],
    "body": [(BOOM_BEYOND, "tracks"), ("stick", "tracks"), ("bucket", "tracks")]
    + [(g, "cab_body") for g in ARM_PARTS[BODY_CAB_FROM:]],
}


def _mujoco_model(env) -> mujoco.MjModel:
    """The scene with one more geom: the boom's capsule beyond ``BODY_TRACKS_FROM``."""
    spec = mujoco.MjSpec.from_file(asset_path())
    length, radius = env.arm.boom_length, env.arm.boom_radius
    spec.body("boom").add_geom(
        name=BOOM_BEYOND,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[BODY_TRACKS_FROM * length, 0, 0, length, 0, 0],
        size=[radius, 0, 0],
        contype=0,
        conaffinity=0,
    )
    return spec.compile()


class MujocoScene:
    """One scenario placed into the MJCF at ``time_s``: ``distances(q)`` are MuJoCo's
    clearances from ``COLLIDERS`` (or from those of ``only``) at joint angles ``q``."""

    def __init__(self, env, model, scenario, heights, time_s):
        self.model, self.data = model, mujoco.MjData(model)
        model.geom_size[model.geom("rock").id, 0] = float(scenario.rock_radius)
        model.hfield_data[:] = terrain.to_hfield_data(np.asarray(heights))
        mocap = jax.jit(lambda s, t: (env._mocap_pos(s, t), env._mocap_quat(s)))
        self.data.mocap_pos[:], self.data.mocap_quat[:] = map(np.asarray, mocap(scenario, time_s))
        self.ids = {n: model.geom(n).id for pairs in PAIRS.values() for p in pairs for n in p}

    def distances(self, q, only=COLLIDERS) -> np.ndarray:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        ids, m, d = self.ids, self.model, self.data
        return np.array(
            [
                min(
                    mujoco.mj_geomDistance(
                        m, d, ids[a], ids[b], DISTMAX if name == "terrain" else 100.0, None
                    )
                    for a, b in PAIRS[name]
                )
                for name in only
            ]
        )


def _bisect(scene, q_clear, q_hit, name, steps=20):
    """The pose between ``q_clear`` (MuJoCo: apart from collider ``name``) and ``q_hit`` (in
    contact) where MuJoCo's distance crosses zero, from the clear side."""
    for _ in range(steps):
        mid = (q_clear + q_hit) / 2
        if scene.distances(mid, (name,))[0] > 0:
            q_clear = mid
        else:
            q_hit = mid
    return q_clear


def _poses(env, scene, scenario, rover_xy, rng):
    """``(N, 3)`` joint angles: random ones facing the rock, the truck or the rover, contacts by
    bisection, and poses just above the ground."""
    lower, upper = np.asarray(env.arm.joint_lower), np.asarray(env.arm.joint_upper)
    q = rng.uniform(lower, upper, size=(24, 3))
    for j, target in enumerate(
        [np.asarray(scenario.rock_xy), np.asarray(scenario.truck_xy), rover_xy]
    ):
        q[8 * j : 8 * j + 8, 0] = np.arctan2(target[1], target[0]) + rng.normal(0, 0.2, 8)
    q[:, 0] = np.clip(q[:, 0], lower[0], upper[0])
    ref = np.array([scene.distances(qq) for qq in q])
    extra = []
    for k, name in enumerate(COLLIDERS):
        hit, clear = np.flatnonzero(ref[:, k] < 0), np.flatnonzero(ref[:, k] > 0.05)
        for h in hit[:2] if clear.size else []:
            c = clear[np.argmin(np.linalg.norm(q[clear] - q[h], axis=-1))]
            extra.append(_bisect(scene, q[c], q[h], name))
    ground = []
    while len(ground) < 6:
        qq = rng.uniform(lower, upper)
        raised = np.concatenate([qq[:1], upper[1:2], qq[2:]])
        if scene.distances(qq, ("terrain",))[0] < 0 < scene.distances(raised, ("terrain",))[0]:
            touch = _bisect(scene, raised, qq, "terrain")
            ground.append(touch + [0.0, rng.uniform(0.0, 0.03), 0.0])
    return np.concatenate([q, np.reshape(extra, (-1, 3)), np.array(ground)])


def clearances_against_mujoco(env, scenarios, rng):
    """Library and MuJoCo clearances, each ``(N, len(COLLIDERS))``, at :func:`_poses` of each
    scenario (also ``experiments/geometry_audit.py``'s, on more scenarios)."""
    model = _mujoco_model(env)
    clearances = jax.jit(jax.vmap(env.clearances, in_axes=(0, None, None, None, None)))
    heights = jax.jit(jax.vmap(env.terrain_heights))(scenarios)
    flatness = jax.jit(jax.vmap(lambda h: terrain.flatness(h, env.config.terrain)))(heights)
    mine, theirs = [], []
    for i in range(len(scenarios)):
        s = scenarios[i]
        direction = np.array([np.cos(s.rover_heading), np.sin(s.rover_heading)])
        time_s = float(-np.dot(np.asarray(s.rover_xy), direction) / float(s.rover_speed))
        rover_xy = np.asarray(s.rover_xy) + float(s.rover_speed) * time_s * direction
        scene = MujocoScene(env, model, s, heights[i], time_s)
        q = _poses(env, scene, s, rover_xy, rng).astype(np.float32)
        # MuJoCo at the float32 angles the library sees.
        theirs.append(np.array([scene.distances(qq) for qq in q]))
        lib = clearances(jnp.asarray(q), s, heights[i], time_s, flatness[i])
        mine.append(np.asarray(lib, float))
    return np.concatenate(mine), np.concatenate(theirs)


@pytest.fixture(scope="module")
def compared(env):
    """Library and MuJoCo clearances, each ``(N, len(COLLIDERS))``, over sampled scenarios."""
    scenarios = ex.sample_scenarios(4, seed=31)
    return clearances_against_mujoco(env, scenarios, np.random.default_rng(5))


@pytest.mark.parametrize("name", ["rock", "rover", "truck", "body"])
def test_exact_colliders_equal_mujoco(compared, name):
    mine, theirs = compared
    k = COLLIDERS.index(name)
    apart = theirs[:, k] > 0
    np.testing.assert_allclose(mine[apart, k], theirs[apart, k], atol=EXACT)
    assert np.all(mine[~apart, k] <= EXACT)  # no contact is called clear
    assert (np.abs(theirs[:, k]) < 0.01).sum() >= 2 and (theirs[:, k] < 0).any()  # at contact


def test_terrain_is_a_close_lower_bound_of_mujoco(env, compared):
    mine, theirs = compared
    within = theirs[:, TERRAIN] < DISTMAX - 1e-6
    mine, theirs = mine[within, TERRAIN], theirs[within, TERRAIN]
    apart = theirs > 0
    assert np.all(mine[apart] <= theirs[apart] + SOLVER)  # a lower bound ...
    assert np.all(mine[~apart] <= SOLVER)  # ... that calls no contact clear
    near = apart & (theirs < env.config.mask_margin)
    assert np.all(mine[near] >= theirs[near] - collision.TERRAIN_TOLERANCE)
    assert near.sum() >= 10 and (~apart).sum() >= 5
