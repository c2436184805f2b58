"""The episode pool: the same episodes as the plain ``lax.scan`` rollout, however they are queued."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from excavator_jax.agents.policy import random_policy
from excavator_jax.core.keys import episode_keys
from excavator_jax.runs.rollout import make_pool_rollout_fn, make_rollout_fn


@pytest.fixture(scope="module")
def both(env, scenarios):
    policy = random_policy()
    keys = episode_keys(5, len(scenarios))
    plain = jax.jit(make_rollout_fn(env, policy))(scenarios, keys, jnp.arange(len(scenarios)))
    # Three slots for eight episodes, at most two restarted per decision: episodes wait in the
    # queue and slots wait for a restart.
    pool = jax.jit(make_pool_rollout_fn(env, policy.init_fn, policy.act_fn, slots=3, refill=2))
    return plain, pool, keys


def test_pool_reproduces_the_plain_rollout(both, scenarios):
    (final, traj), pool, keys = both
    out, pooled = pool(None, scenarios, keys, None, jnp.asarray(len(scenarios)))
    for name in ("success", "collided", "timed_out", "collided_with", "t"):
        np.testing.assert_array_equal(getattr(out, name), getattr(final, name), err_msg=name)
    for name in ("path_length", "min_clearance"):
        np.testing.assert_allclose(getattr(out, name), getattr(final, name), atol=1e-4)
    for name in ("allowed", "action", "active"):
        np.testing.assert_array_equal(getattr(pooled, name), getattr(traj, name), err_msg=name)
    for name in ("qpos", "obs", "bucket"):
        np.testing.assert_allclose(getattr(pooled, name), getattr(traj, name), atol=1e-4)


def test_pool_runs_only_the_counted_episodes(both, scenarios):
    (final, _), pool, keys = both
    out, traj = pool(None, scenarios, keys, None, jnp.asarray(5))
    np.testing.assert_array_equal(out.t[:5], final.t[:5])
    assert np.all(np.asarray(out.t[5:]) == 0)
    assert not np.any(np.asarray(traj.active[5:]))


def test_an_act_in_blocks_gives_the_same_episodes(both, env, scenarios):
    """``Policy.act_block``: three slots acted on two at a time (a block and a remainder)."""
    (final, traj), _, keys = both
    policy = random_policy()
    pool = jax.jit(
        make_pool_rollout_fn(env, policy.init_fn, policy.act_fn, slots=3, refill=2, act_block=2)
    )
    out, pooled = pool(None, scenarios, keys, None, jnp.asarray(len(scenarios)))
    np.testing.assert_array_equal(out.t, final.t)
    np.testing.assert_array_equal(pooled.action, traj.action)
    blocked = policy._replace(act_block=3)
    again, _ = jax.jit(make_rollout_fn(env, blocked))(scenarios, keys, jnp.arange(len(scenarios)))
    np.testing.assert_array_equal(again.t, final.t)
    np.testing.assert_array_equal(again.success, final.success)


def test_the_runner_s_reset_and_pool_programs_play_the_plain_rollout(both, env, scenarios):
    """``run_pool``: the queue's reset (``reset_queue``) and the pool from its start states
    (``run_pool_from_starts``), two programs, play the plain rollout's episodes. (A queue of
    ``MIN_SLOTS``: the programs of the padded queue below.)"""
    from excavator_jax.runs.rollout import MIN_SLOTS, ChunkRunner

    (final, traj), _, _ = both
    runner = ChunkRunner(env, random_policy(), scenarios, 5, len(scenarios), queue=MIN_SLOTS)
    out, pooled = runner(0)
    for name in ("success", "collided", "timed_out", "collided_with", "t"):
        np.testing.assert_array_equal(getattr(out, name), getattr(final, name), err_msg=name)
    for name in ("allowed", "action", "active"):
        np.testing.assert_array_equal(getattr(pooled, name), getattr(traj, name), err_msg=name)
    np.testing.assert_allclose(pooled.qpos, traj.qpos, atol=1e-4)


def test_a_padded_queue_runs_the_same_episodes(env, scenarios):
    """``ChunkRunner(queue=...)``: a small set in a larger run's program, the same decisions.

    Three episodes alone (a queue of three) and padded into a queue of ``MIN_SLOTS``: the
    programs of ``tests/test_evaluation.py``'s chunks of three and of its default chunk, which
    the session's compilation cache holds when that file ran first."""
    from excavator_jax.runs.rollout import MIN_SLOTS, ChunkRunner

    policy, few = random_policy(), scenarios[:3]
    plain = ChunkRunner(env, policy, few, 3, chunk_size=len(few))
    padded = ChunkRunner(env, policy, few, 3, chunk_size=len(few), queue=MIN_SLOTS)
    assert (plain.size, plain.slots) == (3, 3)
    assert (padded.size, padded.slots) == (MIN_SLOTS, MIN_SLOTS)
    assert padded.starts == range(0, 3, MIN_SLOTS)
    (out, traj), (out_p, traj_p) = plain(0), padded(0)
    assert out_p.t.shape == out.t.shape == (len(few),)
    for name in ("success", "collided", "t"):
        np.testing.assert_array_equal(getattr(out_p, name), getattr(out, name), err_msg=name)
    np.testing.assert_array_equal(traj_p.action, traj.action)
