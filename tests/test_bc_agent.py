"""BC trained from a demonstration set and acting in the environment through the policy spec."""

import json

import numpy as np

from excavator_jax import bc, demos, evaluate, policies


def test_bc_from_demos_acts_within_the_mask(env, scenarios, tmp_path):
    recorded = demos.collect_demos(
        policies.random_policy(), scenarios[:4], 0, env=env, progress=False
    )
    out = bc.train_bc_from_demos(
        recorded, str(tmp_path / "bc"), grid="none", seed=0, progress=False
    )
    json.dumps(out)
    assert set(out) == {"best", "table"} and len(out["table"]) == 1
    policy = policies.policy_from_spec(f"bc:{tmp_path / 'bc'}", env)
    assert policy.name == "bc"
    again = demos.collect_demos(policy, scenarios[4:6], 1, env=env, progress=False)
    chosen = np.take_along_axis(again.masks, again.actions[..., None], -1)[..., 0]
    assert np.all(chosen[again.valid])
    summary, _ = evaluate.evaluate(policy, scenarios[4:6], 1, env=env, progress=False)
    assert summary["n_episodes"] == 2
