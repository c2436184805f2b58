"""The MJX excavator scene: the MJCF asset, its ids, and the arm's kinematic chain.

The asset ``assets/excavator.xml`` (the servo machine; ``assets/excavator_hydraulic.xml`` for the
hydraulic one, ``sim.hydraulics``) holds the machine (three hinges: cab swing, boom, stick; the
bucket at a fixed loaded curl), the truck, the rock, the rover and the terrain heightfield. This
module loads it once, looks ids up once, and extracts the arm's kinematic chain (pivot offsets,
link lengths, bucket offset, capsule radii) from the compiled model, so that the same geometry is
available two ways:

* ``mjx_arm_points``: through ``mjx.kinematics`` on the MJX model (used where gradients through
  the MJX model are the point, and as the reference in tests);
* ``arm_points``: the same chain in closed form, a few trigonometric operations per pose. The
  lookahead evaluates seven actions times several steps at every decision of every episode; on a
  CPU the closed form is what makes thousands of episodes per second possible. Tests check that
  both agree to float precision.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from importlib import resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from excavator_jax.core.host import entry_point, padded_count

# MJX prints a note to stdout when its optional Warp backend is absent (it is, on CPU); keep the
# command line's output to what the library says.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

#: Joint order in ``qpos``/``qvel``/``ctrl``.
JOINTS: tuple[str, ...] = ("swing", "boom", "stick")

#: Reference points of the arm, in the order of the second-to-last axis of ``arm_points``.
ARM_SITES: tuple[str, ...] = ("boom_base", "stick_base", "stick_tip", "bucket")


#: The packaged MJCF scene of each machine (``config.DYNAMICS``).
ASSETS: dict[str, str] = {"servo": "excavator.xml", "hydraulic": "excavator_hydraulic.xml"}


def asset_path(dynamics: str = "servo") -> str:
    """Path of the packaged MJCF scene of the ``dynamics`` machine."""
    return str(resources.files("excavator_jax") / "assets" / ASSETS[dynamics])


def load_model(path: str | None = None) -> mujoco.MjModel:
    """Compile the MJCF scene into a ``mujoco.MjModel``."""
    return mujoco.MjModel.from_xml_path(path or asset_path())


def is_hydraulic(model: mujoco.MjModel) -> bool:
    """Whether ``model`` is a hydraulic machine (its drives' numerics, ``sim.hydraulics``)."""
    return any(model.numeric(i).name == "flow_limit" for i in range(model.nnumeric))


def load_physics_model(
    path: str | None = None, model: mujoco.MjModel | None = None
) -> mujoco.MjModel:
    """The scene's arm dynamics alone: the MJCF without what does not act on the arm.

    Contacts and constraints are off, so the mocap bodies (truck, rock, rover), the geoms, sites,
    cameras, lights, sensors and assets do not move the arm; each moving body keeps the inertia
    of the whole scene's compiled model, wherever that came from, and the bodies without joints
    are fused into their parents (``world``, ``cab``, ``boom``, ``stick``: the stick carries the
    bucket). Stepping this model moves the arm as the whole scene does (the same floats to
    rounding: XLA compiles the smaller model differently; tests check an episode's joint angles
    to 1e-5 rad) at a fraction of the cost, because ``mjx.kinematics`` has nothing else to place
    and a shorter chain to walk (``experiments/bench_env.py`` measures a step).

    Args:
      path: the MJCF file (the packaged scene by default).
      model: the whole scene compiled from it, if already loaded.
    """
    full = load_model(path) if model is None else model
    spec = mujoco.MjSpec.from_file(path or asset_path())
    for body in [b for b in spec.bodies if b.mocap]:
        spec.delete(body)
    for kind in ("sensors", "geoms", "sites", "cameras", "lights"):
        for element in list(getattr(spec, kind)):
            spec.delete(element)
    for kind in ("hfields", "meshes", "materials", "textures"):
        for element in list(getattr(spec, kind)):
            spec.delete(element)
    for body in spec.bodies:
        if body.name and full.body(body.name).dofnum[0] > 0:
            b = full.body(body.name)
            body.mass, body.ipos, body.iquat, body.inertia = b.mass[0], b.ipos, b.iquat, b.inertia
            body.explicitinertial = True
    # The bodies without joints (the undercarriage, the bucket) merge into their parents: the
    # same composite inertia on a shorter chain, which MJX's tree passes walk level by level.
    # The hydraulic machine keeps its payload a body of its own, so that each episode can set
    # its mass (``hydraulics.with_payload``): its chain stays unfused (about 30 % more per step).
    spec.compiler.fusestatic = not is_hydraulic(full)
    return spec.compile()


@dataclasses.dataclass(frozen=True)
class ArmGeometry:
    """The arm's kinematic chain and collision radii, read from the compiled model.

    All lengths in metres, angles in radians. The chain is: swing hinge about world z at the cab
    origin; the boom hinge at ``boom_offset`` in the cab frame, rotating about -y (positive angle
    raises the boom); the stick hinge at ``boom_length`` along the boom's x axis, same axis; the
    bucket centre at ``bucket_offset`` (x, z) in the stick frame (from the stick pivot).
    """

    cab_origin: tuple[float, float, float]
    boom_offset: tuple[float, float, float]
    boom_length: float
    stick_length: float
    bucket_offset: tuple[float, float]
    boom_radius: float
    stick_radius: float
    bucket_radius: float
    joint_lower: tuple[float, float, float]
    joint_upper: tuple[float, float, float]
    joint_speed: tuple[float, float, float]

    @property
    def lower(self) -> jax.Array:
        return jnp.asarray(self.joint_lower, jnp.float32)

    @property
    def upper(self) -> jax.Array:
        return jnp.asarray(self.joint_upper, jnp.float32)

    @property
    def speed(self) -> jax.Array:
        return jnp.asarray(self.joint_speed, jnp.float32)


def arm_geometry(model: mujoco.MjModel) -> ArmGeometry:
    """Read the kinematic chain, radii, joint ranges and servo speed limits from ``model``."""

    def body(name):
        return model.body(name)

    def geom(name):
        return model.geom(name)

    stick_tip = model.site("stick_tip").pos
    bucket = model.site("bucket").pos
    bucket_body = body("bucket").pos
    ranges = np.stack([model.joint(j).range for j in JOINTS])
    if is_hydraulic(model):  # the drives' flow limits; their ctrl is a torque
        speeds = np.asarray(model.numeric("flow_limit").data)
    else:  # the velocity servos' commanded speed range
        speeds = np.array([model.actuator(j).ctrlrange[1] for j in JOINTS])
    cab = body("cab").pos + body("undercarriage").pos
    return ArmGeometry(
        cab_origin=tuple(float(v) for v in cab),
        boom_offset=tuple(float(v) for v in body("boom").pos),
        boom_length=float(body("stick").pos[0]),
        stick_length=float(stick_tip[0]),
        bucket_offset=(float(bucket_body[0] + bucket[0]), float(bucket_body[2] + bucket[2])),
        boom_radius=float(geom("boom").size[0]),
        stick_radius=float(geom("stick").size[0]),
        bucket_radius=float(geom("bucket").size[0]),
        joint_lower=tuple(float(v) for v in ranges[:, 0]),
        joint_upper=tuple(float(v) for v in ranges[:, 1]),
        joint_speed=tuple(float(v) for v in speeds),
    )


@entry_point("geometry")
def arm_points(qpos: jax.Array, geometry: ArmGeometry) -> jax.Array:
    """Closed-form forward kinematics of the arm (jitted, ``geometry`` static: from the host, one
    program per shape of ``qpos``).

    Args:
      qpos: ``(..., 3)`` joint angles (swing, boom, stick), radians.
      geometry: the arm's chain, from ``arm_geometry``.

    Returns:
      ``(..., 4, 3)`` world positions, metres, of ``ARM_SITES``: boom pivot, stick pivot,
      stick tip, bucket centre.
    """
    swing, boom, stick = qpos[..., 0], qpos[..., 1], qpos[..., 2]
    ox, oy, oz = geometry.boom_offset
    cx, cy, cz = geometry.cab_origin
    elbow = boom + stick
    bx, bz = geometry.bucket_offset
    # Planar (radial, height) coordinates in the cab's vertical plane.
    r0, z0 = jnp.full_like(boom, ox), jnp.full_like(boom, oz)
    r1 = r0 + geometry.boom_length * jnp.cos(boom)
    z1 = z0 + geometry.boom_length * jnp.sin(boom)
    r2 = r1 + geometry.stick_length * jnp.cos(elbow)
    z2 = z1 + geometry.stick_length * jnp.sin(elbow)
    r3 = r1 + bx * jnp.cos(elbow) - bz * jnp.sin(elbow)
    z3 = z1 + bx * jnp.sin(elbow) + bz * jnp.cos(elbow)
    radial = jnp.stack([r0, r1, r2, r3], axis=-1)
    height = jnp.stack([z0, z1, z2, z3], axis=-1)
    c, s = jnp.cos(swing)[..., None], jnp.sin(swing)[..., None]
    lateral = jnp.full_like(radial, oy)
    x = cx + c * radial - s * lateral
    y = cy + s * radial + c * lateral
    z = cz + height
    return jnp.stack([x, y, z], axis=-1)


def arm_points_on_host(qpos, geometry: ArmGeometry) -> np.ndarray:
    """:func:`arm_points` of host joint angles ``(n, 3)``, as a NumPy ``(n, 4, 3)`` array.

    One compiled program per power of two of ``n`` (at least 16; the angles padded with their
    last row), where the same operations run eagerly compile a score of small ones for every
    ``n``: for the host's own uses (the scenarios' reach table, figures)."""
    q = np.asarray(qpos, np.float32).reshape(-1, 3)
    rows = padded_count(len(q), 16)
    padded = np.concatenate([q, np.repeat(q[-1:], rows - len(q), 0)]) if len(q) else q
    return np.asarray(arm_points(padded, geometry))[: len(q)]


@dataclasses.dataclass(frozen=True)
class Scene:
    """The compiled scene: host model, MJX model, ids and arm geometry, looked up once; and the
    arm's dynamics alone (``load_physics_model``), host and MJX, which the environment steps."""

    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    physics_mj_model: mujoco.MjModel
    physics_mjx_model: mjx.Model
    geometry: ArmGeometry
    site_ids: tuple[int, ...]
    mocap_truck: int
    mocap_rock: int
    mocap_rover: int

    @property
    def dynamics(self) -> str:
        """``"hydraulic"`` or ``"servo"``: the machine this scene's MJCF describes."""
        return "hydraulic" if is_hydraulic(self.mj_model) else "servo"


def make_scene(path: str | None = None, dynamics: str = "servo") -> Scene:
    """Load the MJCF scene (``path``, else the packaged one of ``dynamics``) and put it on the
    device."""
    path = path or asset_path(dynamics)
    model = load_model(path)
    physics = load_physics_model(path, model)
    # This process's own first device (MJX's default is the run's first, which in a run over
    # several processes only process 0 can read: ``core.processes``).
    device = jax.local_devices()[0]
    return Scene(
        mj_model=model,
        mjx_model=mjx.put_model(model, device=device),
        physics_mj_model=physics,
        physics_mjx_model=mjx.put_model(physics, device=device),
        geometry=arm_geometry(model),
        site_ids=tuple(model.site(name).id for name in ARM_SITES),
        mocap_truck=int(model.body("truck").mocapid[0]),
        mocap_rock=int(model.body("rock").mocapid[0]),
        mocap_rover=int(model.body("rover").mocapid[0]),
    )


def mjx_arm_points(scene: Scene, qpos: jax.Array, mjx_model: mjx.Model | None = None) -> jax.Array:
    """Arm reference points through ``mjx.kinematics`` (differentiable in the model's fields).

    Args:
      scene: the compiled scene.
      qpos: ``(3,)`` joint angles, radians (vmap for batches).
      mjx_model: optionally a modified MJX model (for gradients with respect to its fields).

    Returns:
      ``(4, 3)`` positions of ``ARM_SITES``, metres.
    """
    model = scene.mjx_model if mjx_model is None else mjx_model
    data = mjx.make_data(model).replace(qpos=qpos)
    data = mjx.kinematics(model, data)
    return data.site_xpos[jnp.asarray(scene.site_ids)]
