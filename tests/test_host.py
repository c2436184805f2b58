"""Host arrays reach the device without a compiled program, with ``jnp.asarray``'s values and
dtypes; the library's entry points are one program on the host and inlined where traced."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from excavator_jax.core.compile_budget import CompileBudget
from excavator_jax.core.host import entry_point, padded_count, to_device

# Shapes no other test makes: eagerly, each would be a new program.
VALUES = [
    np.linspace(0.0, 1.0, 37),  # float64: float32 on the device (x64 off)
    np.arange(41, dtype=np.int64),  # int64: int32
    np.ones((3, 43), bool),
    [[0.5, 1.5], [2.5, 3.5], [4.5, 5.5]],
    2.75,
    np.float32(1.25),
]


@pytest.mark.parametrize("value", VALUES, ids=lambda v: type(v).__name__)
def test_to_device_is_jnp_asarray_without_a_program(value):
    with CompileBudget() as budget:
        moved = to_device(value)
    expected = jnp.asarray(value)
    assert budget.programs == 0
    assert isinstance(moved, jax.Array) and moved.shape == expected.shape
    assert moved.dtype == expected.dtype
    np.testing.assert_array_equal(np.asarray(moved), np.asarray(expected))


def test_to_device_converts_on_the_host():
    x = np.linspace(-2.0, 2.0, 47)
    with CompileBudget() as budget:
        as_f32 = to_device(x, np.float32)
        as_i32 = to_device([0.0, 1.0, 2.0], np.int32)
    assert budget.programs == 0
    np.testing.assert_array_equal(np.asarray(as_f32), x.astype(np.float32))
    assert as_i32.dtype == np.int32
    np.testing.assert_array_equal(np.asarray(as_i32), [0, 1, 2])


def test_padded_counts_are_powers_of_two_at_least_the_floor():
    assert [padded_count(n, 16) for n in (0, 1, 16, 17, 33)] == [16, 16, 16, 32, 64]
    assert padded_count(1000, 64) == 1024 and padded_count(5, 48) == 48


def test_arm_points_on_host_are_arm_points_from_one_program_per_power_of_two(env):
    from excavator_jax.sim.scene import arm_points, arm_points_on_host

    rng = np.random.default_rng(0)
    lower, upper = np.asarray(env.arm.joint_lower), np.asarray(env.arm.joint_upper)
    q = rng.uniform(lower, upper, (29, 3)).astype(np.float32)
    first = arm_points_on_host(q[:19], env.arm)  # 19 and 29 rows: both padded to 32
    with CompileBudget() as budget:
        points = arm_points_on_host(q, env.arm)
    assert budget.programs == 0 and isinstance(points, np.ndarray)
    assert points.shape == (29, 4, 3)
    np.testing.assert_array_equal(first, points[:19])
    np.testing.assert_allclose(points, np.asarray(arm_points(jnp.asarray(q), env.arm)), atol=1e-5)


def test_an_entry_point_is_one_program_on_the_host_and_inlined_where_traced():
    @entry_point("scale")
    def f(x, scale):
        return jnp.sin(x) * scale + jnp.cos(x)

    x = np.linspace(0.0, 1.0, 29, dtype=np.float32)
    with CompileBudget() as budget:
        np.testing.assert_allclose(f(x, 3.0), np.sin(x) * 3.0 + np.cos(x), rtol=1e-6)
        f(x + 1.0, 3.0)  # the same shape and static argument: the same program
    assert budget.programs == 1
    # Traced by a caller, its operations are the caller's own: no nested call remains.
    names = [e.primitive.name for e in jax.make_jaxpr(lambda y: f(y, 3.0) + 1.0)(x).eqns]
    assert "jit" not in names and "pjit" not in names
    assert names.count("sin") == 1 and names.count("cos") == 1
