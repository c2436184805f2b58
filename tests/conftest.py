"""Shared, compiled-once fixtures: JIT compilation dominates the suite's time on CPU."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import excavator_jax as ex

# Start JAX's backend now, with one CPU device: the command line, called in-process by the tests,
# would otherwise give it one device per core for the rest of the session. (Subprocess runs of the
# command line do get one device per core.)
jax.devices()
# The command line's persistent compilation cache, for the whole session (the in-process
# command line turns it on anyway): the subprocesses the tests start find these programs there.
ex.enable_compilation_cache()


#: The test files that take longest, longest first (measured in a cold suite of 2 workers: the
#: quick study alone is about a sixth of it). With one worker per core and whole files per
#: worker (``--dist loadfile --no-loadscope-reorder``: pytest-xdist would otherwise order files by
#: their number of tests), a long file started last runs alone at the end while the other core
#: idles; the short files fill in at the end.
SLOW_FIRST = (
    "test_study.py",
    "test_bench.py",
    "test_cli.py",
    "test_evaluation.py",
    "test_inference.py",
    "test_rollout.py",
    "test_bc_agent.py",
    "test_reproduce.py",
    "test_wheel.py",
    "test_scene.py",
    "test_features.py",
    "test_human.py",
    "test_expert.py",
    "test_teleop_window.py",
    "test_env.py",
    "test_bc.py",
    "test_collision.py",
    "test_determinism.py",
    "test_calibrate.py",
    "test_notebook.py",
)


def pytest_collection_modifyitems(config, items):
    """The files of :data:`SLOW_FIRST` first, in that order; the others after, as collected."""
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def env():
    """The process's default environment: the one the in-process command line uses, so that the
    tests and the command line share compiled rollouts."""
    from excavator_jax.sim.env import default_env

    return default_env()


@pytest.fixture(scope="session")
def scenarios():
    """Eight valid LHS scenarios, drawn once."""
    return ex.sample_scenarios(8, seed=123)


@pytest.fixture(scope="session")
def reset_fn(env):
    return jax.jit(jax.vmap(env.reset))


@pytest.fixture(scope="session")
def step_fn(env):
    return jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="session")
def random_rollout_fn(env):
    """``f(states, key) -> (final_state, trajectory)``: 150 random masked decisions, vmapped."""

    def rollout(states, key):
        def body(states, k):
            keys = jax.random.split(k, states.t.shape[0])
            logits = jnp.where(states.allowed, 0.0, -jnp.inf)
            actions = jax.vmap(jax.random.categorical)(keys, logits)
            nxt = jax.vmap(env.step)(states, actions)
            return nxt, (nxt.data.qpos, nxt.t, nxt.done, nxt.success, nxt.collided, actions)

        keys = jax.random.split(key, env.config.max_decisions)
        return jax.lax.scan(body, states, keys)

    return jax.jit(rollout)


@pytest.fixture(scope="session")
def still_demos(scenarios):
    """A valid three-episode demonstration set made without a simulator: the arm holds still."""
    from excavator_jax.runs.demos import Demos
    from excavator_jax.sim.env import OBS_SIZE

    batch = scenarios[:3]
    e, t = len(batch), 150
    start = np.asarray(batch.start_qpos, np.float32)
    return Demos(
        scenarios=batch,
        qpos=np.repeat(start[:, None], t, axis=1),
        obs=np.random.default_rng(0).normal(size=(e, t, OBS_SIZE)).astype(np.float32),
        actions=np.full((e, t), 6, np.int32),
        masks=np.ones((e, t, 7), bool),
        lengths=np.arange(1, e + 1, dtype=np.int32) * 5,
        success=np.zeros(e, bool),
        collided=np.zeros(e, bool),
        path_length=np.ones(e, np.float32),
        styles=np.full(e, -1, np.int32),
        meta={"demonstrator": "still", "seed": 0},
    )


@pytest.fixture(scope="module")
def pool_programs():
    """``record()``: a context in which every ``rollout.run_pool`` call is also noted by its
    program (the static arguments and the shapes of the traced ones); yields the set of them.
    Unlike the jit's cache size, it does not depend on what ran before in the process or on
    ``jax.clear_caches``."""
    import contextlib

    from excavator_jax.runs import rollout

    @contextlib.contextmanager
    def record():
        seen, original = set(), rollout.run_pool

        def noting(*args, **kwargs):
            leaves = jax.tree.leaves(args)
            shapes = tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves)
            seen.add((str(jax.tree.structure(args)), shapes, tuple(sorted(kwargs.items()))))
            return original(*args, **kwargs)

        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(rollout, "run_pool", noting)
            yield seen

    return record
