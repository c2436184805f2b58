import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.sim import collision
from excavator_jax.sim.scenarios import FIELDS, ScenarioConfig


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_exactly_n_deterministic_per_seed(scenarios):
    again = ex.sample_scenarios(8, seed=123)
    assert len(scenarios) == 8
    assert _same(scenarios, again)
    assert not _same(scenarios, ex.sample_scenarios(8, seed=124))
    for name, (shape, _, _) in FIELDS.items():
        assert np.shape(getattr(scenarios, name)) == (8, *shape)


def test_the_start_check_compiles_once_for_every_set_size(monkeypatch):
    """``sample_scenarios`` checks the drawn layouts' start poses in blocks of ``CHECK_BLOCK``: a
    set whose layouts fill several blocks runs the program a small set compiled, not one of its
    own size."""
    from excavator_jax.sim import scenarios

    ex.sample_scenarios(8, seed=123)
    checks = dict(scenarios._CHECKS)
    compiled = {key: check._cache_size() for key, check in checks.items()}
    calls = []
    for key, check in checks.items():
        monkeypatch.setitem(
            scenarios._CHECKS, key, lambda sc, check=check: calls.append(len(sc)) or check(sc)
        )
    big = ex.sample_scenarios(300, seed=123)  # 750 layouts drawn
    assert len(big) == 300
    assert len(calls) > 1 and set(calls) == {scenarios.CHECK_BLOCK}  # several blocks checked
    assert {key: check._cache_size() for key, check in checks.items()} == compiled


def test_paper_split_sizes():
    train, evaluation = ex.paper_split(seed=0)
    assert len(train) == 40 and len(evaluation) == 30
    assert not np.array_equal(train.rock_xy[:30], evaluation.rock_xy)


def test_constraints_hold_for_every_drawn_scenario(env, scenarios, reset_fn):
    cfg = ScenarioConfig()
    objects = env.objects
    times = jnp.linspace(0.0, env.config.episode_seconds, env.config.max_decisions + 1)
    rover_r = float(np.hypot(*objects.rover_half[:2]))
    # Every scenario's rover path and truck boxes, in one compiled call.
    paths, trucks = jax.jit(
        jax.vmap(
            lambda s: (
                env.poses(s, times).rover_centre[:, :2],
                collision.truck_box_poses(env.poses(s, 0.0), objects),
            )
        )
    )(scenarios)
    for i in range(len(scenarios)):
        s = scenarios[i]
        rover = np.asarray(paths[i])
        # Rover keeps clear of the rock, the machine and the truck over its whole path.
        d_rock = np.linalg.norm(rover - s.rock_xy, axis=-1) - s.rock_radius - rover_r
        d_machine = np.linalg.norm(rover, axis=-1) - objects.machine_radius - rover_r
        assert d_rock.min() >= cfg.rover_path_clearance - 1e-3
        assert d_machine.min() >= cfg.rover_path_clearance - 1e-3
        assert d_rock[0] >= cfg.rover_min_distance - 1e-3
        for c, h in trucks:
            d_truck = (
                np.linalg.norm(rover - np.asarray(c[i, :2]), axis=-1)
                - np.hypot(*np.asarray(h[i, :2]))
                - rover_r
            )
            assert d_truck.min() >= cfg.rover_path_clearance - 1e-3
        # The rover crosses the workspace.
        assert np.linalg.norm(rover, axis=-1).min() <= cfg.rover_offset[1] + 1e-3
    # Start pose collision-free on the environment's own terrain grid, not in the dump area.
    states = reset_fn(scenarios)
    clear = jax.jit(
        jax.vmap(lambda st: env.clearances(st.data.qpos, st.scenario, st.heights, 0.0))
    )(states)
    assert np.all(np.asarray(clear) > 0.0)
    # The dump area is reachable: some boom/stick pose at the dump's azimuth puts the bucket in it.
    boom = np.linspace(env.arm.joint_lower[1], env.arm.joint_upper[1], 41)
    stick = np.linspace(env.arm.joint_lower[2], env.arm.joint_upper[2], 41)
    bb, kk = np.meshgrid(boom, stick)
    for i in range(len(scenarios)):
        s = scenarios[i]
        poses = env.poses(s, 0.0)
        dump = poses.truck_centre + collision.rotate_z(
            jnp.asarray(objects.dump_centre), poses.truck_yaw
        )
        az = np.arctan2(dump[1], dump[0])
        q = np.stack([np.full(bb.size, az), bb.ravel(), kk.ravel()], -1)
        pts = ex.arm_points(jnp.asarray(q, jnp.float32), env.arm)
        inside = collision.dump_sdf(pts[:, 3], poses, objects) < 0
        assert bool(jnp.any(inside)), f"dump area of scenario {i} out of reach"


def test_save_load_round_trip(tmp_path, scenarios):
    path = tmp_path / "s.npz"
    ex.save_scenarios(str(path), scenarios)
    assert _same(ex.load_scenarios(str(path)), scenarios)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("rock_radius", np.nan, "rock_radius: NaN or inf in episode 2"),
        ("rover_speed", np.inf, "rover_speed: NaN or inf"),
        ("rock_radius", 50.0, "rock_radius: value .* outside the bounds"),
        ("start_qpos", 9.0, "start_qpos: value"),
    ],
)
def test_bad_values_name_the_field(scenarios, field, value, message):
    arrays = {k: np.array(v) for k, v in dataclasses.asdict(scenarios).items()}
    arrays[field][2] = value
    with pytest.raises(ValueError, match=message):
        ex.validate_scenarios(arrays)


def test_payloads_come_from_their_own_stream_and_old_files_read_the_default(tmp_path, scenarios):
    """``payload_kg`` lies in the documented range, is the same for the same seed, and is the
    only thing its stream draws: the other fields are those of the LHS alone (the draws of the
    layout never see it), and a file without it reads ``DEFAULT_PAYLOAD_KG``."""
    from excavator_jax.sim import hydraulics
    from excavator_jax.sim.scenarios import PAYLOAD_STREAM

    drawn = ex.sample_scenarios(len(scenarios), seed=0)
    lo, hi = hydraulics.PAYLOAD_RANGE_KG
    assert np.all((drawn.payload_kg >= lo) & (drawn.payload_kg <= hi))
    assert np.ptp(drawn.payload_kg) > 100.0
    expected = np.random.default_rng([0, PAYLOAD_STREAM]).uniform(lo, hi, len(drawn))
    np.testing.assert_array_equal(drawn.payload_kg, expected.astype(np.float32))
    arrays = {k: np.array(v) for k, v in dataclasses.asdict(drawn).items()}
    del arrays["payload_kg"]  # a file written before the field existed
    path = tmp_path / "old_layout.npz"
    np.savez(path, format_version=np.int32(1), **arrays)
    old = ex.load_scenarios(str(path))
    np.testing.assert_array_equal(old.payload_kg, np.full(len(drawn), 1250.0, np.float32))
    for field in arrays:
        np.testing.assert_array_equal(getattr(old, field), getattr(drawn, field))
    with pytest.raises(ValueError, match="payload_kg: value"):
        ex.validate_scenarios({**arrays, "payload_kg": np.full(len(drawn), -5.0)})


def test_bad_shapes_and_files(tmp_path, scenarios):
    arrays = {k: np.array(v) for k, v in dataclasses.asdict(scenarios).items()}
    with pytest.raises(ValueError, match="truck_xy: expected shape"):
        ex.validate_scenarios({**arrays, "truck_xy": arrays["truck_xy"][:, :1]})
    with pytest.raises(ValueError, match="rock_xy: has 3 episodes"):
        ex.validate_scenarios({**arrays, "rock_xy": arrays["rock_xy"][:3]})
    missing = dict(arrays)
    del missing["rover_speed"]
    with pytest.raises(ValueError, match="missing field.*rover_speed"):
        ex.validate_scenarios(missing)
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match="cannot read"):
        ex.load_scenarios(str(corrupt))
    with pytest.raises(ValueError, match="no such file"):
        ex.load_scenarios(str(tmp_path / "absent.npz"))
    old = tmp_path / "old.npz"
    np.savez(old, format_version=np.int32(0), **arrays)
    with pytest.raises(ValueError, match="format_version"):
        ex.load_scenarios(str(old))
