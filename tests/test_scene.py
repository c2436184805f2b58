import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.scene import ARM_SITES, mjx_arm_points


def test_asset_has_the_scene(env):
    m = env.mj_model
    assert m.nu == 3 and m.nq == 3
    assert m.opt.gravity[2] == pytest.approx(-1.62)
    for body in ("truck", "rock", "rover"):
        assert m.body(body).mocapid[0] >= 0
    assert m.hfield("terrain").nrow[0] == env.config.terrain.rows
    # Contact-free solver: collisions are events.
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT


def test_closed_form_kinematics_matches_mjx(env):
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(env.arm.lower), np.asarray(env.arm.upper)
    q = jnp.asarray(rng.uniform(lo, hi, size=(16, 3)), jnp.float32)
    closed = ex.arm_points(q, env.arm)
    viamjx = jax.vmap(lambda qq: mjx_arm_points(env.scene, qq))(q)
    assert closed.shape == (16, len(ARM_SITES), 3)
    np.testing.assert_allclose(closed, viamjx, atol=2e-5)


def test_arm_geometry_is_a_20_tonne_class_machine(env):
    arm = env.arm
    assert arm.boom_length == pytest.approx(5.7)
    assert arm.stick_length == pytest.approx(2.9)
    # Reach at ground level about 9–10 m.
    q = jnp.array([0.0, 0.0, env.arm.upper[2]])
    assert 8.5 < float(ex.arm_points(q, arm)[3, 0]) < 10.5
