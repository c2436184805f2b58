"""Episode keys, and key arrays cut and joined on the host: the same keys as JAX's indexing."""

import contextlib
import logging

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.agents.policy import random_policy
from excavator_jax.core.compile_budget import CompileBudget
from excavator_jax.core.keys import concat_keys, episode_keys, split_seed, stack_keys, take_keys
from excavator_jax.runs.rollout import MIN_SLOTS, ChunkRunner, _contexts_of


def _data(keys):
    return np.asarray(jax.random.key_data(keys))


def test_episode_keys_fold_each_index_into_the_seed():
    keys = episode_keys(7, 5)
    base = jax.random.key(7)
    for i in range(5):
        np.testing.assert_array_equal(_data(keys[i]), _data(jax.random.fold_in(base, i)))
    # A longer set starts with the same keys, and one of the same power of two compiles nothing.
    with CompileBudget() as budget:
        nine = episode_keys(7, 9)
    np.testing.assert_array_equal(_data(nine)[:5], _data(keys))
    assert nine.shape == (9,) and budget.programs == 0


def test_a_split_seed_and_stacked_keys_are_jax_s():
    for seed, n in ((0, 2), (12345, 3), (2**40 + 7, 2)):
        keys = split_seed(seed, n)
        assert isinstance(keys, tuple) and len(keys) == n
        expected = jax.random.split(jax.random.key(seed), n)
        np.testing.assert_array_equal(np.stack([_data(k) for k in keys]), _data(expected))
    a, b = split_seed(5)
    stacked = stack_keys([a, b, a])
    assert stacked.shape == (3,) and jax.random.key_impl(stacked) == jax.random.key_impl(a)
    np.testing.assert_array_equal(_data(stacked), _data(jnp.stack([a, b, a])))


def test_taken_and_joined_keys_are_jax_s():
    keys = episode_keys(3, 6)
    index = np.array([5, 0, 0, 2])
    taken = take_keys(keys, index)
    assert jax.random.key_impl(taken) == jax.random.key_impl(keys)
    np.testing.assert_array_equal(_data(taken), _data(keys[jnp.asarray(index)]))
    joined = concat_keys([keys[:2], episode_keys(4, 3)])
    np.testing.assert_array_equal(
        _data(joined), _data(jnp.concatenate([keys[:2], episode_keys(4, 3)]))
    )
    # The keys draw what the original keys draw.
    np.testing.assert_array_equal(
        jax.random.uniform(taken[0], (3,)), jax.random.uniform(keys[5], (3,))
    )


@contextlib.contextmanager
def _compiled_names():
    names = []

    class Noting(logging.Handler):
        def emit(self, record):
            message = record.getMessage()
            if message.startswith("Compiling "):
                names.append(message.split(" with ")[0].removeprefix("Compiling "))

    logger, handler = logging.getLogger("jax"), Noting()
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            yield names
    finally:
        logger.removeHandler(handler)


def test_sets_of_new_sizes_on_one_program_compile_nothing(env, scenarios):
    """A chunk is cut on the host: sets of sizes not seen before, padded into one compiled
    queue, compile nothing, not even their episode keys (drawn for a power of two and cut)."""
    policy = random_policy()
    first = ChunkRunner(env, policy, scenarios[:3], 3, chunk_size=3, queue=MIN_SLOTS)(0)
    # Sizes no other test runs (the fixture's scenarios repeated).
    more = jax.tree.map(lambda x: np.concatenate([x, x]), scenarios)
    with _compiled_names() as names:
        runs = [
            ChunkRunner(env, policy, more[:n], 3, chunk_size=n, queue=MIN_SLOTS)(0)
            for n in (11, 13)
        ]
    assert names == [], names
    # Episode i's decisions depend on its key and scenario alone.
    for out, _ in runs:
        np.testing.assert_array_equal(out.t[:3], first[0].t)


def test_numpy_contexts_are_taken_on_the_host_and_traced():
    """A policy's NumPy contexts (``SharedProgram``'s absent members carry such) are cut with
    NumPy by ``ChunkRunner`` and taken by a traced index inside a plain rollout's program."""
    policy = random_policy()._replace(contexts={"a": np.arange(6.0).reshape(3, 2)})
    index = np.array([4, 0, 2])
    host = _contexts_of(policy, index)
    assert isinstance(host["a"], np.ndarray)
    traced = jax.jit(lambda i: _contexts_of(policy, i))(jnp.asarray(index))
    np.testing.assert_array_equal(traced["a"], host["a"])
    np.testing.assert_array_equal(host["a"], [[2.0, 3.0], [0.0, 1.0], [4.0, 5.0]])
