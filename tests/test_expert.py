"""The expert demonstrator: allowed actions, determinism, styles, success, and its cost model.

One compiled rollout (the style a traced argument) serves every test that rolls episodes out.
"""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.agents.expert import (
    ExpertCarry,
    ExpertConfig,
    ExpertStyle,
    _shared_poses,
    _structured_plans,
    candidate_plans,
    expert_init,
    expert_policy,
    expert_styles,
    plan_cost_fn,
)
from excavator_jax.runs.rollout import MIN_SLOTS, ChunkRunner, reset_queue, run_pool_from_starts

EPISODES = 4
CONFIG = ExpertConfig()


def _style(**kw) -> ExpertStyle:
    """A style with float32 array fields, so that styles share one compiled function."""
    style = dataclasses.replace(ExpertStyle(), **kw)
    return jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), style)


@pytest.fixture(scope="module")
def rollout_fn(env):
    """``f(style, scenarios, seed) -> (outcome, actions (T, B), masks (T, B, 7), live (T, B))``.

    The episodes as the library's demonstrations run them (``rollout.ChunkRunner``, a queue of
    ``MIN_SLOTS``), the style a traced context: every style runs one compiled program, the one
    ``demos.collect_styled_demos(expert.EXPERT, ...)`` of a few scenarios runs.
    """

    compiled, resets = [], []  # the pool and reset programs each call added

    def rollout(style, scenarios, seed):
        policy = expert_policy(env, [style], CONFIG)
        before = run_pool_from_starts._cache_size(), reset_queue._cache_size()
        out, traj = ChunkRunner(env, policy, scenarios, seed, chunk_size=MIN_SLOTS)(0)
        compiled.append(run_pool_from_starts._cache_size() - before[0])
        resets.append(reset_queue._cache_size() - before[1])
        assert sum(compiled) <= 1, "a style compiled a pool program of its own"
        assert sum(resets) <= 1, "a style compiled a reset of its own"
        return out, traj.action.T, np.swapaxes(traj.allowed, 0, 1), traj.active.T

    return rollout


@pytest.fixture(scope="module")
def episodes(scenarios):
    return scenarios[:EPISODES]


@pytest.fixture(scope="module")
def default_run(rollout_fn, episodes):
    return rollout_fn(_style(), episodes, 0)


def test_expert_only_picks_allowed_actions(default_run):
    _, actions, masks, live = default_run
    chex.assert_shape(actions, (150, EPISODES))
    chosen = np.take_along_axis(masks, actions[..., None], axis=-1)[..., 0]
    assert live.sum() > 0
    assert np.all(chosen[live]), "a masked action was taken"


def test_expert_succeeds_quickly(default_run):
    final, *_ = default_run
    assert int(final.success.sum()) >= EPISODES - 1, (final.success, final.collided_with)
    assert np.all(final.success | final.collided | final.timed_out)  # every episode ended
    # An expert needs about a third of the 150-decision limit.
    assert np.median(final.t[final.success]) <= 70, final.t


def test_expert_is_deterministic_per_key(rollout_fn, episodes, default_run):
    again = rollout_fn(_style(), episodes, 0)
    np.testing.assert_array_equal(again[1], default_run[1])
    np.testing.assert_array_equal(again[0].t, default_run[0].t)


def test_safety_margin_changes_behaviour(rollout_fn, episodes, default_run):
    """The expert knows its arm's clearance (the modular-IRL model has no notion of it): a wider
    margin keeps the arm further from the rock and the rover, with the same keys."""
    bold = rollout_fn(_style(safety_margin=0.2), episodes, 0)
    careful = rollout_fn(_style(safety_margin=1.2), episodes, 0)
    assert not np.array_equal(bold[1], careful[1])
    both = bold[0].success & careful[0].success
    assert both.sum() >= 2
    assert np.mean(careful[0].min_clearance[both]) > np.mean(bold[0].min_clearance[both]) + 0.2


@pytest.fixture(scope="module")
def act_fn(env):
    policy = expert_policy(env, [ExpertStyle()], CONFIG)
    return jax.jit(jax.vmap(policy.act_fn, in_axes=(None, 0, 0, 0))), policy


def test_masked_first_actions_are_never_chosen(act_fn, reset_fn, episodes):
    act, policy = act_fn
    states = reset_fn(episodes)
    styles = jax.tree.map(lambda c: jnp.repeat(c, EPISODES, 0), policy.contexts)
    init = jax.vmap(policy.init_fn, in_axes=(None, 0, 0, 0))
    carry = init(None, states, jax.random.split(jax.random.key(1), EPISODES), styles)
    keys = jax.random.split(jax.random.key(2), EPISODES)
    # Only swing-left allowed: it is chosen whatever its cost.
    only = jnp.zeros((EPISODES, 7), bool).at[:, 4].set(True)
    actions, (_, new) = act(None, carry, states.replace(allowed=only), keys)
    np.testing.assert_array_equal(actions, 4)
    assert np.all(new.plan[:, 0] == 4) and np.all(new.last_action == 4)
    # Nothing allowed: no-op.
    actions, _ = act(None, carry, states.replace(allowed=jnp.zeros((EPISODES, 7), bool)), keys)
    np.testing.assert_array_equal(actions, ex.NOOP)


def test_candidate_plans_shape_and_warm_start():
    plan = jnp.arange(CONFIG.horizon, dtype=jnp.int32) % 7
    carry = ExpertCarry(plan=plan, last_action=jnp.int32(0))
    plans_fn = jax.jit(candidate_plans, static_argnums=2)
    plans = plans_fn(carry, jax.random.key(0), CONFIG)
    chex.assert_shape(plans, (CONFIG.num_candidates, CONFIG.horizon))
    assert plans.dtype == jnp.int32
    assert np.all((plans >= 0) & (plans < 7))
    warm = np.concatenate([plan[1:], plan[-1:]])
    assert any(np.array_equal(row, warm) for row in np.asarray(plans))
    np.testing.assert_array_equal(plans, plans_fn(carry, jax.random.key(0), CONFIG))


def test_shared_poses_are_those_of_equal_plan_prefixes():
    plan, pose, source = _shared_poses(CONFIG)
    structured = len(_structured_plans(CONFIG))
    assert source.shape == (CONFIG.num_candidates, 2 * CONFIG.horizon)
    # 7 prefixes of 4 decisions (8 poses) and 49 suffixes of 8 decisions, then 33 drawn plans.
    assert len(plan) == 7 * 8 + 49 * 16 + (CONFIG.num_candidates - structured) * 24
    np.testing.assert_array_equal(pose[source], np.broadcast_to(np.arange(24), source.shape))
    rows = _structured_plans(CONFIG)
    for i in range(structured):
        for j in range(2 * CONFIG.horizon):
            k = plan[source[i, j]]
            assert np.array_equal(rows[k, : j // 2 + 1], rows[i, : j // 2 + 1])
    assert np.all(source[structured:] >= source[:structured].max() + 1)


def test_a_plan_costs_the_same_whether_its_poses_are_shared_or_not(env, reset_fn, episodes):
    """The drawn rows' poses are all checked: put structured plans there, same costs."""
    cost = jax.jit(plan_cost_fn(env, CONFIG))
    # Indexed on the host: eagerly, each leaf's slice and the update would compile a program.
    state = jax.tree.map(lambda x: x[0], jax.device_get(reset_fn(episodes)))
    carry = expert_init(state, jax.random.key(0), CONFIG)
    plans = np.array(candidate_plans(carry, jax.random.key(3), CONFIG))
    structured = len(_structured_plans(CONFIG))
    drawn = CONFIG.num_candidates - structured
    picked = np.random.default_rng(0).choice(structured, drawn, replace=False)
    plans[structured:] = plans[picked]
    costs = np.asarray(cost(_style(safety_margin=0.7), plans, jnp.int32(ex.NOOP), state))
    assert np.all(np.isfinite(costs)) and np.ptp(costs) > 0
    np.testing.assert_array_equal(costs[structured:], costs[picked])


def test_expert_styles_are_distinct_and_deterministic():
    styles = expert_styles(6, seed=3)
    assert styles == expert_styles(6, seed=3)
    assert styles != expert_styles(6, seed=4)
    assert len(set(styles)) == 6
    assert {s.detour_side for s in styles} == {-1.0, 0.0, 1.0}
    assert all(0.3 <= s.safety_margin <= 0.9 and s.temperature > 0 for s in styles)
    with pytest.raises(ValueError, match="k:"):
        expert_styles(0, seed=0)
