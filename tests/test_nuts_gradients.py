"""``experiments.nuts_gradients``: its count of the mode search's evaluations is the true count."""

import jax
import jax.numpy as jnp

from excavator_jax.irl.inference.warmup import find_mode
from experiments.nuts_gradients import mode_search_evaluations


def logdensity(p):
    return -0.5 * jnp.sum((p["x"] - jnp.array([1.0, -2.0])) ** 2 / jnp.array([1.0, 9.0]))


def test_the_callback_counts_every_evaluation_of_the_mode_search():
    starts = {"x": jnp.array([[4.0, 3.0], [-3.0, 0.5]])}
    counted = mode_search_evaluations(logdensity, starts, 6)
    calls = []

    def python_counted(p):
        calls.append(1)
        return logdensity(p)

    with jax.disable_jit():  # every evaluation runs in Python, counted without a callback
        for chain in range(2):
            find_mode(python_counted, {"x": starts["x"][chain]}, 6)
    assert counted == len(calls)
    assert counted >= 2 * (6 + 2)  # at least one per iteration, and the last two comparisons
