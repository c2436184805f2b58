import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.sim.scene import ARM_SITES, mjx, mjx_arm_points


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
    viamjx = jax.jit(jax.vmap(lambda qq: mjx_arm_points(env.scene, qq)))(q)
    assert closed.shape == (16, len(ARM_SITES), 3)
    np.testing.assert_allclose(closed, viamjx, atol=2e-5)


def test_arm_geometry_is_a_20_tonne_class_machine(env):
    arm = env.arm
    assert arm.boom_length == pytest.approx(5.7)
    assert arm.stick_length == pytest.approx(2.9)
    # Reach at ground level about 9–10 m.
    q = jnp.array([0.0, 0.0, env.arm.upper[2]])
    assert 8.5 < float(ex.arm_points(q, arm)[3, 0]) < 10.5


def test_physics_model_moves_the_arm_as_the_whole_scene_does(env):
    """The arm's dynamics alone, stepped by MJX (what the environment steps), against the whole
    scene with its mocap bodies placed, stepped by MuJoCo itself: the same inertias (the bucket
    fused into the stick), and the same joint angles and rates over 150 decisions of random
    commands from 8 random poses."""
    full, arm = env.scene.mj_model, env.scene.physics_mj_model
    assert arm.nmocap == arm.ngeom == arm.nsite == 0 and arm.nq == full.nq and arm.nu == full.nu
    # The bodies without joints are fused into their parents: the stick carries the bucket.
    assert [arm.body(i).name for i in range(arm.nbody)] == ["world", "cab", "boom", "stick"]
    for name in ("cab", "boom"):
        i, j = arm.body(name).id, full.body(name).id
        for field in ("mass", "ipos", "iquat", "inertia", "gravcomp"):
            key = "body_" + field
            np.testing.assert_array_equal(getattr(arm, key)[i], getattr(full, key)[j])
    for name in ("cab", "boom", "stick"):
        i, j = arm.body(name).id, full.body(name).id
        assert arm.body_subtreemass[i] == pytest.approx(full.body_subtreemass[j])
        assert arm.body_gravcomp[i] == full.body_gravcomp[j] == 1.0
    rng = np.random.default_rng(3)
    lo, hi = np.asarray(env.arm.lower), np.asarray(env.arm.upper)
    qpos = rng.uniform(lo, hi, size=(8, 3)).astype(np.float32)
    speed = np.asarray(env.arm.speed)
    ctrl = (rng.uniform(-1, 1, size=(8, 150, 3)) * speed).astype(np.float32)
    scenarios = ex.sample_scenarios(8, seed=3)

    def run(data, commands):
        def decision(d, c):
            step = lambda _, d: mjx.step(env.scene.physics_mjx_model, d)
            d = jax.lax.fori_loop(0, env.substeps, step, d.replace(ctrl=c))
            return d, (d.qpos, d.qvel)

        return jax.lax.scan(decision, data, commands)[1]

    d_arm = jax.jit(jax.vmap(lambda q: mjx.make_data(env.scene.physics_mjx_model).replace(qpos=q)))(
        qpos
    )
    q_arm, v_arm = jax.jit(jax.vmap(run))(d_arm, jnp.asarray(ctrl))
    # The whole scene, on MuJoCo's own engine: every body, the mocap bodies where the episode's
    # scenario puts them.
    mocap_pos = np.asarray(jax.jit(jax.vmap(lambda s: env._mocap_pos(s, 0.0)))(scenarios))
    mocap_quat = np.asarray(jax.jit(jax.vmap(env._mocap_quat))(scenarios))
    q_full, v_full = np.zeros(ctrl.shape), np.zeros(ctrl.shape)
    data = mujoco.MjData(full)
    for e in range(len(qpos)):
        mujoco.mj_resetData(full, data)
        data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = qpos[e], mocap_pos[e], mocap_quat[e]
        for k in range(ctrl.shape[1]):
            data.ctrl[:] = ctrl[e, k]
            for _ in range(env.substeps):
                mujoco.mj_step(full, data)
            q_full[e, k], v_full[e, k] = data.qpos, data.qvel
    np.testing.assert_allclose(q_arm, q_full, atol=1e-5)
    np.testing.assert_allclose(v_arm, v_full, atol=1e-4)
    assert float(np.max(np.abs(q_full[:, -1] - q_full[:, 0]))) > 0.1  # the arm moved


def test_a_figures_bucket_path_is_the_arm_points_of_its_rows(env):
    """``plots.bucket_path`` pads the angles to a power of two for one compiled program; the
    centres it returns are those of the rows asked for, and only those."""
    from excavator_jax.studies import plots

    rng = np.random.default_rng(0)
    lo, hi = np.asarray(env.arm.lower), np.asarray(env.arm.upper)
    qpos = rng.uniform(lo, hi, size=(40, 3)).astype(np.float32)
    for length in (1, 23, 40):
        path = plots.bucket_path(env, qpos, length)
        assert path.shape == (length, 3)
        eager = np.asarray(ex.arm_points(qpos[:length], env.arm))[:, 3]
        np.testing.assert_allclose(path, eager, rtol=0, atol=1e-5)  # float32 rounding, metres
