"""BC trained from a demonstration set and acting in the environment through the policy spec."""

import json

import jax
import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.agents import bc
from excavator_jax.agents.policy import random_policy
from excavator_jax.runs import demos, evaluation, registry


@pytest.mark.slow
def test_bc_from_demos_acts_within_the_mask(env, scenarios, tmp_path):
    recorded = demos.collect_demos(random_policy(), scenarios[:4], 0, env=env, progress=False)
    out = bc.train_bc_from_demos(
        recorded, str(tmp_path / "bc"), grid="none", seed=0, progress=False
    )
    json.dumps(out)
    assert set(out) == {"best", "table"} and len(out["table"]) == 1
    policy = registry.policy_from_spec(f"bc:{tmp_path / 'bc'}", env)
    assert policy.name == "bc"
    again = demos.collect_demos(policy, scenarios[4:6], 1, env=env, progress=False)
    chosen = np.take_along_axis(again.masks, again.actions[..., None], -1)[..., 0]
    assert np.all(chosen[again.valid])
    summary, _ = evaluation.evaluate(policy, scenarios[4:6], 1, env=env, progress=False)
    assert summary["n_episodes"] == 2 and summary["decoding"] == "greedy"
    # Sampled, the same network picks other actions than its argmax somewhere.
    sampler = registry.policy_from_spec(f"bc:{tmp_path / 'bc'}", env, decoding="sample")
    assert sampler.decoding == "sample" and sampler.act_fn == policy.act_fn  # one program
    assert not bool(sampler.contexts["greedy"][0]) and bool(policy.contexts["greedy"][0])
    sampled = demos.collect_demos(sampler, scenarios[4:6], 1, env=env, progress=False)
    assert not np.array_equal(sampled.actions, again.actions)
    chosen = np.take_along_axis(sampled.masks, sampled.actions[..., None], -1)[..., 0]
    assert np.all(chosen[sampled.valid])


@pytest.mark.slow
def test_cli_train_bc(env, scenarios, tmp_path, capsys):
    from excavator_jax.apps.cli import main

    recorded = demos.collect_demos(random_policy(), scenarios[:3], 2, env=env, progress=False)
    path = str(tmp_path / "d.npz")
    demos.save_demos(path, recorded)
    out = str(tmp_path / "bc")
    assert main(["train-bc", "--demos", path, "--out", out, "--grid", "none"]) == 0
    grid = json.loads(open(tmp_path / "bc" / "grid.json").read())
    assert set(grid) == {"best", "table"}
    assert registry.policy_from_spec(f"bc:{out}", env).name == "bc"
    s, e = str(tmp_path / "s.npz"), str(tmp_path / "e.json")
    ex.save_scenarios(s, scenarios[:2])
    argv = ["evaluate", "--policy", f"bc:{out}", "--scenarios", s, "--out", e]
    assert main([*argv, "--decoding", "sample"]) == 0
    assert json.loads(open(e).read())["decoding"] == "sample"
    assert main(argv) == 0
    assert json.loads(open(e).read())["decoding"] == "greedy"  # BC's own default
    capsys.readouterr()
    assert main([*argv, "--decoding", "softmax"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert (
        main(["train-bc", "--demos", str(tmp_path / "absent.npz"), "--out", str(tmp_path / "b2")])
        == 2
    )
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "b2").exists()


def test_irl_and_bc_as_members_of_one_program_play_as_themselves(env, scenarios, tmp_path):
    """``policy.SharedProgram``: each member gives its own episodes (bitwise), keeps its name
    and decoding, and all members run one compiled pool program, a member whose act runs in
    blocks (``act_block``) included: the network acting on the 64 slots in blocks of 3 (21 and
    a remainder) plays the episodes of the network alone acting on all slots at once, the
    program of ``test_bc_from_demos_acts_within_the_mask`` (the same shape)."""
    from flax import nnx

    from excavator_jax.agents import modular
    from excavator_jax.agents.bc.checkpoint import save_bc
    from excavator_jax.agents.bc.model import MLP
    from excavator_jax.agents.bc.train import BCConfig
    from excavator_jax.agents.policy import SharedProgram
    from excavator_jax.core.errors import InputError
    from excavator_jax.runs import rollout

    config = BCConfig()  # the default shape, as train_bc_from_demos above trains
    model = MLP(ex.OBS_SIZE, width=config.width, depth=config.depth, rngs=nnx.Rngs(3))
    save_bc(model, config, tmp_path / "bc")
    theta = {"r": [[0.3, 0.7], [0.9, 0.1]], "gamma": [[0.9, 0.8]] * 2, "eta": [0.02, 0.05]}
    plain_bc = bc.bc_policy(str(tmp_path / "bc"), episode_greedy=[False, True], env=env)
    agents = [
        modular.irl_policy(env, theta, episode_greedy=[True, False]),
        plain_bc._replace(act_block=3),  # its act over the episodes in blocks of 3
    ]
    alone = [agents[0], plain_bc]
    shared = SharedProgram(agents)
    # The default chunk: the IRL agent alone runs the program of every small IRL evaluation.
    run = lambda p: evaluation.rollout_episodes(p, scenarios[:4], 7, env=env, progress=False)
    before = rollout.run_pool_from_starts._cache_size()
    members = [shared.member(p) for p in agents]
    played = [run(members[0])]
    resets = rollout.reset_queue._cache_size()
    assert resets >= 1  # the queue's reset ran as a program of its own
    played.append(run(members[1]))
    assert rollout.run_pool_from_starts._cache_size() == before + 1  # one for every member
    for agent, member, results, own_agent in zip(agents, members, played, alone):
        assert (member.name, member.decoding) == (agent.name, agent.decoding)
        for name, got, own in zip(results._fields, results, run(own_agent)):
            np.testing.assert_array_equal(got, own, err_msg=f"{agent.name}: {name}")
    # Three pool programs ran on this queue (the members', each agent's alone), one reset.
    assert rollout.reset_queue._cache_size() == resets
    assert not np.array_equal(played[0].decisions, played[1].decisions)
    with pytest.raises(InputError, match="'random' is not of a member family"):
        shared.member(random_policy())
    assert shared.join(random_policy()) == random_policy()  # its own program
    # The act block is part of a family: the network acting on all episodes at once is not one.
    assert shared.join(plain_bc) is plain_bc


def test_a_template_is_of_the_family_of_every_checkpoint_of_its_shape(env, tmp_path):
    """``bc.bc_template``: an untrained network of a grid shape has the functions of a trained
    checkpoint of that shape and inputs (so it stands for it in a ``SharedProgram``), and not
    those of another shape; ``bc.grid_shapes`` lists the shapes a grid may choose."""
    from flax import nnx

    from excavator_jax.agents.bc.agent import bc_logits
    from excavator_jax.agents.bc.checkpoint import save_bc
    from excavator_jax.agents.bc.model import MLP
    from excavator_jax.agents.bc.train import BCConfig
    from excavator_jax.core.errors import InputError
    from excavator_jax.irl.dataset import OBJECTS

    assert bc.grid_shapes("quick") == [(64, 3), (256, 3)]
    assert len(bc.grid_shapes("paper")) == 9
    assert bc.grid_shapes("none", BCConfig(width=32, depth=2)) == [(32, 2)]
    with pytest.raises(InputError, match="grid: expected one of"):
        bc.grid_shapes("huge")
    features_in = 2 * ex.NUM_ACTIONS * len(OBJECTS)
    for inputs, size in (("obs", ex.OBS_SIZE), ("lookahead", features_in)):
        folder = tmp_path / inputs
        model = MLP(size, width=16, depth=2, rngs=nnx.Rngs(5))
        save_bc(model, BCConfig(width=16, depth=2), folder, inputs=inputs)
        trained = bc.bc_policy(str(folder), env=env)
        template = bc.bc_template(16, 2, inputs=inputs, env=env)
        assert (template.init_fn, template.act_fn) == (trained.init_fn, trained.act_fn)
        assert template.name == trained.name
        other = bc.bc_template(16, 3, inputs=inputs, env=env)
        assert other.act_fn != trained.act_fn
        # A placeholder: the same family and weights of the same shapes, made in NumPy (nothing
        # compiled), every logit 0 and finite.
        held = bc.bc_template(16, 2, inputs=inputs, env=env, placeholder=True)
        assert (held.init_fn, held.act_fn) == (trained.init_fn, trained.act_fn)
        assert jax.tree.structure(held.weights) == jax.tree.structure(trained.weights)
        for mine, theirs in zip(jax.tree.leaves(held.weights), jax.tree.leaves(trained.weights)):
            assert isinstance(mine, np.ndarray) and mine.dtype == theirs.dtype
            assert mine.shape == theirs.shape
        logits = bc_logits(held.act_fn.graphdef, held.weights, np.ones(size, np.float32), None)
        assert np.array_equal(np.asarray(logits), np.zeros(ex.NUM_ACTIONS))
    with pytest.raises(InputError, match="inputs: expected one of obs, lookahead"):
        bc.bc_template(16, 2, inputs="pixels")
