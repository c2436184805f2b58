"""Action-mask variants: what each one checks, and episodes of one run with different variants."""

import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.agents.policy import random_policy
from excavator_jax.runs import evaluation
from excavator_jax.sim.collision import COLLIDERS
from excavator_jax.sim.config import MASKS
from excavator_jax.sim.env import MASK_COLLIDERS, checked_colliders


def test_variants_check_the_documented_colliders():
    assert MASKS == ("oracle", "no_rover", "no_obstacles", "limits")
    assert MASK_COLLIDERS["oracle"] == COLLIDERS
    assert set(MASK_COLLIDERS["no_rover"]) == set(COLLIDERS) - {"rover"}
    assert set(MASK_COLLIDERS["no_obstacles"]) == {"truck", "terrain", "body"}
    assert MASK_COLLIDERS["limits"] == ()
    np.testing.assert_array_equal(checked_colliders("limits"), np.zeros(len(COLLIDERS), bool))
    with pytest.raises(ex.InputError, match="mask"):
        checked_colliders("none")
    with pytest.raises(ex.InputError, match="mask"):
        ex.EnvConfig(mask="everything")


@pytest.fixture(scope="module")
def by_mask(env):
    """Random agents on 16 scenarios, once with every episode's own variant, once per variant."""
    scenarios = ex.sample_scenarios(16, seed=31)
    names = np.array([MASKS[i % len(MASKS)] for i in range(16)])
    policy = random_policy()
    run = lambda mask: evaluation.evaluate(policy, scenarios, 7, env=env, progress=False, mask=mask)
    mixed = run(names)[1]
    alone = {m: run(m)[1] for m in ("oracle", "limits")}
    return names, mixed, alone


def test_the_oracle_prevents_collisions_that_limits_allow(by_mask):
    """The oracle keeps the arm from driving into anything; only the moving rover can still run
    into an arm whose every move it masks (no-op is always allowed): it does to 3 to 5 of 64
    random agents in one of these scenarios, with the sphere chain the arm had and with the
    MJCF's capsules alike."""
    _, _, alone = by_mask
    still = [COLLIDERS.index(c) for c in COLLIDERS if c != "rover"]
    assert not alone["oracle"].collided_with[:, still].any()
    assert alone["oracle"].collided.sum() <= 2
    assert alone["limits"].collided.sum() >= 4  # a random arm without the mask hits things


def test_per_episode_variants_equal_separate_runs(by_mask):
    names, mixed, alone = by_mask
    for mask, results in alone.items():
        rows = names == mask
        np.testing.assert_array_equal(mixed.success[rows], results.success[rows])
        np.testing.assert_array_equal(mixed.decisions[rows], results.decisions[rows])
        np.testing.assert_array_equal(mixed.collided_with[rows], results.collided_with[rows])
