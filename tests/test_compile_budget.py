"""``CompileBudget`` counts what JAX compiles while it is open, from ``jax.monitoring``."""

import jax
import jax.numpy as jnp

from excavator_jax.core.compile_budget import CompileBudget


def test_a_budget_counts_the_programs_compiled_while_it_is_open():
    def fresh(x):  # a function no other test compiles
        return jnp.sin(x) * 3.25 + jnp.cumsum(x)

    f = jax.jit(fresh)
    seven, nine, eleven = jnp.ones(7), jnp.ones(9), jnp.ones(11)  # (each a program too)
    with CompileBudget() as outer:
        with CompileBudget() as inner:
            f(seven).block_until_ready()
        f(seven).block_until_ready()  # compiled already: nothing more
        f(nine).block_until_ready()  # another shape: another program
    f(eleven).block_until_ready()  # after the budgets closed: not theirs
    assert inner.programs == 1 and outer.programs == 2
    assert 0 < inner.backend_compile_s <= outer.backend_compile_s
    assert 0 < inner.trace_lower_s <= outer.trace_lower_s
    record = outer.as_dict()
    assert set(record) == {"programs", "backend_compile_s", "trace_lower_s", "cache_hits"}
    # The suite's persistent cache may hold them: loaded, not compiled, they count as hits.
    assert record["programs"] == 2 and 0 <= record["cache_hits"] <= 2
