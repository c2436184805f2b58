"""The human-like demonstrator: allowed actions, persistence, delay, pauses, styles, the registry."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax import human, policies
from excavator_jax.human import HumanConfig, HumanStyle, human_styles


def _style(**kw) -> HumanStyle:
    return jax.tree.map(
        lambda v: jnp.asarray(v, jnp.float32), dataclasses.replace(HumanStyle(), **kw)
    )


@pytest.fixture(scope="module")
def recorded(env, scenarios):
    """Three episodes from two operator styles, through the registry (the command line's path)."""
    return policies.collect_styled_demos("human", env, scenarios[:3], 0, 2, progress=False)


def test_demos_from_styles_are_valid_and_finish(recorded):
    ex.demos.validate_demos(recorded)  # every action was allowed by its mask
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
def act(env):
    """One decision of the operator, jitted per decoding."""

    def make(decoding):
        init = human.HumanInit(HumanConfig(), decoding)
        step = human.HumanAct(env, HumanConfig(), decoding)
        return jax.jit(
            lambda style, state, key: step(None, init(None, state, key, style), state, key)
        )

    return {d: make(d) for d in ("greedy", "sample")}


def test_greedy_draws_nothing_at_random(env, scenarios, act):
    state = env.reset(scenarios[0])
    style = _style(pause_rate=1.0)
    a1, (_, c1) = act["greedy"](style, state, jax.random.key(1))
    a2, (_, c2) = act["greedy"](style, state, jax.random.key(2))
    assert int(a1) == int(a2) and int(c1.pause_left) == 0
    assert float(c1.rover_speed) == pytest.approx(float(scenarios[0].rover_speed))
    # Sampling, the same operator always lets go: a pause of at least one decision.
    a3, (_, c3) = act["sample"](style, state, jax.random.key(1))
    assert int(a3) == ex.NOOP and int(c3.held) == ex.NOOP


def test_it_remembers_what_it_saw_newest_first(env, scenarios, act):
    state = env.reset(scenarios[1])
    style = _style(pause_rate=0.0)
    _, (_, carry) = act["greedy"](style, state, jax.random.key(0))
    np.testing.assert_allclose(carry.seen, np.broadcast_to(state.qpos, carry.seen.shape))
    step = human.HumanAct(env, HumanConfig(), "greedy")
    moved = env.step(state, 0)
    _, (_, after) = jax.jit(step)(None, (style, carry), moved, jax.random.key(0))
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
    policy = policies.policy_from_spec("human", env)
    assert policy.name == "human" and policy.decoding == "sample"
    assert policies.policy_from_spec("human", env, decoding="greedy").decoding == "greedy"
    assert policies.default_decoding("human") == "sample"
    with pytest.raises(ex.InputError, match="only the expert and human policies have styles"):
        policies.collect_styled_demos("random", env, None, 0, 2)
