"""The human-like demonstrator: allowed actions, persistence, delay, pauses, styles, the registry."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.agents import human
from excavator_jax.agents.human import HumanConfig, HumanStyle, human_styles
from excavator_jax.runs import registry
from excavator_jax.runs.demos import validate_demos


def _style(**kw) -> HumanStyle:
    return jax.tree.map(
        lambda v: jnp.asarray(v, jnp.float32), dataclasses.replace(HumanStyle(), **kw)
    )


@pytest.fixture(scope="module")
def recorded(env, scenarios):
    """Three episodes from two operator styles, through the registry (the command line's path)."""
    return registry.styled_demos_from_spec("human", env, scenarios[:3], 0, 2, progress=False)


def test_demos_from_styles_are_valid_and_finish(recorded):
    validate_demos(recorded)  # every action was allowed by its mask
    assert (
        recorded.meta["policy"] == "human --styles 2" and recorded.meta["demonstrator"] == "human"
    )
    assert recorded.meta["decoding"] == "sample" and len(recorded.meta["styles"]) == 2
    np.testing.assert_array_equal(recorded.styles, [0, 1, 0])
    assert recorded.success.sum() >= 2 and not recorded.collided.any()


def test_it_holds_an_action_unless_forced_or_letting_go(recorded):
    """A run of a moving action shorter than the style's hold ends only where the mask refuses
    the action or the operator lets go of the joystick (a no-op: a pause)."""
    styles = recorded.meta["styles"]
    for e in range(len(recorded)):
        actions = recorded.actions[e, : recorded.lengths[e]]
        hold = styles[recorded.styles[e]]["min_hold"]
        run = 1
        for t in range(1, len(actions)):
            if actions[t] == actions[t - 1]:
                run += 1
                continue
            a = actions[t - 1]
            if a != ex.NOOP and run < hold:
                assert actions[t] == ex.NOOP or not recorded.masks[e, t, a], (e, t)
            run = 1
    runs = [
        np.diff(np.flatnonzero(np.diff(r[:n], prepend=-1, append=-1)))
        for r, n in zip(recorded.actions, recorded.lengths)
    ]
    assert np.mean(np.concatenate(runs)) >= 3.0  # long runs of one action


@pytest.fixture(scope="module")
def planner(env):
    return human.HumanPlanner(env, HumanConfig())


@pytest.fixture(scope="module")
def act(planner):
    """The operator's first decision of an episode, the decoding a traced flag."""

    @jax.jit
    def first(style, state, key, greedy):
        return planner.act(style, planner.init(style, state, key, greedy), state, key, greedy)

    return first


def test_greedy_draws_nothing_at_random(env, scenarios, act):
    state = env.reset(scenarios[0])
    style = _style(pause_rate=1.0)
    a1, c1 = act(style, state, jax.random.key(1), True)
    a2, _ = act(style, state, jax.random.key(2), True)
    assert int(a1) == int(a2) and int(c1.pause_left) == 0
    assert float(c1.rover_speed) == pytest.approx(float(scenarios[0].rover_speed))
    # Sampling, the same operator always lets go: a pause of at least one decision.
    a3, c3 = act(style, state, jax.random.key(1), False)
    assert int(a3) == ex.NOOP and int(c3.held) == ex.NOOP
    assert act._cache_size() == 1  # both decodings: one program


def test_both_decodings_run_one_compiled_pool(env, scenarios, recorded):
    """The decoding is a traced flag, as the expert's: the greedy operator's demonstrations of
    the sampled ones' queue compile no pool and no reset of their own."""
    from excavator_jax.runs.rollout import reset_queue, run_pool_from_starts

    before = run_pool_from_starts._cache_size(), reset_queue._cache_size()
    greedy = registry.styled_demos_from_spec(
        "human", env, scenarios[:3], 0, 2, decoding="greedy", progress=False
    )
    assert (run_pool_from_starts._cache_size(), reset_queue._cache_size()) == before
    assert greedy.meta["decoding"] == "greedy" and recorded.meta["decoding"] == "sample"
    assert not np.array_equal(greedy.actions, recorded.actions)


def test_it_remembers_what_it_saw_newest_first(env, scenarios, act, planner):
    state = env.reset(scenarios[1])
    style = _style(pause_rate=0.0)
    _, carry = act(style, state, jax.random.key(0), True)
    np.testing.assert_allclose(carry.seen, np.broadcast_to(state.qpos, carry.seen.shape))
    moved = env.step(state, 0)
    _, after = jax.jit(planner.act)(style, carry, moved, jax.random.key(0), True)
    np.testing.assert_allclose(after.seen[0], moved.qpos)
    np.testing.assert_allclose(after.seen[1:], carry.seen[:-1])


def test_the_believed_rover_is_where_it_was_seen(env, scenarios):
    s = jax.tree.map(jnp.asarray, scenarios[2])
    carry = human.HumanCarry(
        seen=jnp.zeros((5, 3)),
        held=jnp.int32(ex.NOOP),
        held_for=jnp.int32(0),
        pause_left=jnp.int32(0),
        rover_speed=s.rover_speed * 1.3,
        rover_heading=s.rover_heading + 0.2,
    )
    believed = human.believed_scenario(s, carry, jnp.float32(4.0))
    truth, guess = env.poses(s, 4.0), env.poses(believed, 4.0)
    np.testing.assert_allclose(guess.rover_centre, truth.rover_centre, atol=1e-4)
    assert (
        float(
            jnp.linalg.norm(env.poses(believed, 8.0).rover_centre - env.poses(s, 8.0).rover_centre)
        )
        > 0.1
    )
    exact = human.believed_scenario(
        s, carry._replace(rover_speed=s.rover_speed, rover_heading=s.rover_heading), 4.0
    )
    np.testing.assert_allclose(
        env.poses(exact, 9.0).rover_centre, env.poses(s, 9.0).rover_centre, atol=1e-4
    )


def test_styles_are_distinct_deterministic_and_whole_where_they_count():
    a, b = human_styles(6, seed=3), human_styles(6, seed=3)
    assert a == b and len({dataclasses.astuple(s) for s in a}) == 6
    assert a != human_styles(6, seed=4)
    assert {s.reaction_delay for s in a} == {1.0, 2.0, 3.0} and {s.min_hold for s in a} == {
        2.0,
        3.0,
        4.0,
    }
    assert all(s.reaction_delay <= HumanConfig().max_delay for s in a)
    with pytest.raises(ex.InputError, match="positive integer"):
        human_styles(0, seed=0)


def test_the_registry_knows_the_operator(env):
    policy = registry.policy_from_spec("human", env)
    assert policy.name == "human" and policy.decoding == "sample"
    assert registry.policy_from_spec("human", env, decoding="greedy").decoding == "greedy"
    assert registry.default_decoding("human") == "sample"
    with pytest.raises(ex.InputError, match="only the expert and human policies have styles"):
        registry.styled_demos_from_spec("random", env, None, 0, 2)
