"""Tests of the behaviour-cloning baseline (``excavator_jax.agents.bc``) on small synthetic demos."""

from __future__ import annotations

import dataclasses
import json
import os

import chex
import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx
from hypothesis import given, settings
from hypothesis import strategies as st

from excavator_jax.agents import bc

A = bc.NUM_ACTIONS
D = 12

# Small, fast settings shared by most tests (one compiled program per distinct shape).
SMALL = bc.BCConfig(width=32, depth=2, dropout=0.1, learning_rate=3e-3, max_epochs=40, patience=5)

#: The evaluation-mode logits compiled once per shape (called eagerly, the module compiles a
#: program per operation and shape).
_jit_logits = jax.jit(bc.bc_logits, static_argnums=0)


def _logits(model, obs, mask):
    return _jit_logits(*nnx.split(model), obs, mask)


class Expert:
    """Deterministic synthetic expert: the allowed action maximising ``z @ weights``.

    Observations are ``z * scale + offset`` with features on very different scales (so the model
    must normalise); only the first ``relevant`` standardised features matter.
    """

    def __init__(self, features=D, relevant=4, seed=0):
        rng = np.random.default_rng(seed)
        self.weights = np.zeros((features, A))
        self.weights[:relevant] = rng.normal(size=(relevant, A))
        self.scale = np.exp(rng.uniform(-2.0, 2.0, features))
        self.offset = rng.normal(size=features) * 5.0
        self.features = features

    def demos(self, episodes, steps, seed, allowed_prob=0.6):
        """``(obs, actions, mask, episode_ids)`` following the BC data contract."""
        rng = np.random.default_rng(seed)
        n = episodes * steps
        z = rng.normal(size=(n, self.features))
        obs = (z * self.scale + self.offset).astype(np.float32)
        mask = rng.random((n, A)) < allowed_prob
        mask[np.arange(n), rng.integers(0, A, n)] = True
        actions = np.argmax(np.where(mask, z @ self.weights, -np.inf), axis=-1).astype(np.int32)
        return obs, actions, mask, np.repeat(np.arange(episodes), steps)


@pytest.fixture(scope="module")
def small_demos():
    return Expert(seed=1).demos(episodes=20, steps=30, seed=2)


@pytest.fixture(scope="module")
def small_run(small_demos):
    return bc.train_bc(*small_demos, SMALL)


def test_defaults_are_the_papers_choice():
    config = bc.BCConfig()
    assert (config.width, config.depth, config.dropout, config.learning_rate) == (
        256,
        3,
        0.1,
        1e-4,
    )


def test_paper_grid_has_81_configurations():
    configs = bc.PAPER_GRID.configs(bc.BCConfig())
    assert len(bc.PAPER_GRID) == len(configs) == 81
    assert len({(c.dropout, c.learning_rate, c.width, c.depth) for c in configs}) == 81
    assert {c.dropout for c in configs} == {0.0, 0.1, 0.3}
    assert {c.learning_rate for c in configs} == {1e-3, 1e-4, 1e-5}
    assert {c.width for c in configs} == {64, 128, 256}
    assert {c.depth for c in configs} == {2, 3, 4}


def test_learns_a_deterministic_expert_on_held_out_episodes():
    expert = Expert(seed=0)
    train = expert.demos(episodes=40, steps=50, seed=10)
    test_obs, test_actions, test_mask, _ = expert.demos(episodes=20, steps=50, seed=11)
    config = bc.BCConfig(
        width=128, depth=2, dropout=0.0, learning_rate=1e-3, max_epochs=300, patience=20
    )
    model, history = bc.train_bc(*train, config)
    act = jax.jit(bc.bc_action_fn(model))
    predicted = np.asarray(act(test_obs, test_mask))
    chex.assert_shape(predicted, test_actions.shape)
    assert np.mean(predicted == test_actions) > 0.9
    assert history["best_val_accuracy"] > 0.9


def test_history_shapes_and_normalisation_state(small_demos, small_run):
    model, history = small_run
    epochs = history["epochs"]
    chex.assert_shape(
        [history["train_loss"], history["val_loss"], history["val_accuracy"]], (epochs,)
    )
    assert np.all(np.isfinite(history["val_loss"]))
    # The statistics are computed on the training episodes and are not parameters.
    obs, _, _, episode_ids = small_demos
    train_idx, _ = bc.split_episodes(episode_ids, SMALL.val_fraction, SMALL.seed)
    np.testing.assert_allclose(model.obs_mean[...], obs[train_idx].mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.obs_std[...], obs[train_idx].std(0), rtol=1e-5)
    assert not any(
        isinstance(v, bc.ObsStat) for _, v in nnx.to_flat_state(nnx.state(model, nnx.Param))
    )


def test_episode_split_is_by_episode_and_deterministic():
    episode_ids = np.repeat(np.arange(10), 7)
    train_idx, val_idx = bc.split_episodes(episode_ids, 0.3, seed=3)
    again = bc.split_episodes(episode_ids, 0.3, seed=3)
    np.testing.assert_array_equal(train_idx, again[0])
    assert not set(episode_ids[train_idx]) & set(episode_ids[val_idx])
    assert len(set(episode_ids[val_idx])) == 3
    assert train_idx.size + val_idx.size == episode_ids.size
    other = bc.split_episodes(episode_ids, 0.3, seed=4)[1]
    assert set(episode_ids[other]) != set(episode_ids[val_idx])


@pytest.fixture(scope="module")
def policy_fns(small_run):
    model, _ = small_run
    graphdef, state = nnx.split(model)
    greedy = jax.jit(chex.assert_max_traces(bc.bc_greedy, n=1), static_argnums=0)
    sample = jax.jit(chex.assert_max_traces(bc.bc_sample, n=1), static_argnums=1)
    return graphdef, state, greedy, sample


@settings(max_examples=40, deadline=None)
@given(
    mask=hnp.arrays(np.bool_, (16, A)),
    obs=hnp.arrays(np.float32, (16, D), elements=st.floats(-50, 50, width=32)),
    seed=st.integers(0, 2**31 - 1),
)
def test_masked_actions_are_never_chosen(policy_fns, mask, obs, seed):
    graphdef, state, greedy, sample = policy_fns
    mask = mask.copy()
    mask[~mask.any(-1), seed % A] = True  # the environment always allows something
    rows = np.arange(16)
    greedy_action = np.asarray(greedy(graphdef, state, obs, mask))
    sampled = np.asarray(sample(jax.random.key(seed), graphdef, state, obs, mask))
    assert mask[rows, greedy_action].all()
    assert mask[rows, sampled].all()
    logits = np.asarray(bc.bc_logits(graphdef, state, obs, mask))
    assert np.all(logits[~mask] == bc.MASKED_LOGIT)
    probs = np.asarray(jax.nn.softmax(logits, -1))
    assert np.all(probs[~mask] == 0.0)


def test_policy_is_pure_and_vmappable(small_run, small_demos):
    model, _ = small_run
    obs, _, mask, _ = small_demos
    graphdef, state = nnx.split(model)
    batched = jax.jit(bc.bc_logits, static_argnums=0)(graphdef, state, obs[:32], mask[:32])
    per_row = jax.jit(jax.vmap(bc.bc_logits, in_axes=(None, None, 0, 0)), static_argnums=0)(
        graphdef, state, obs[:32], mask[:32]
    )
    chex.assert_shape(batched, (32, A))
    chex.assert_trees_all_close(batched, per_row, rtol=1e-5, atol=1e-5)
    # Evaluation mode: no dropout, so two calls agree and the module's own call agrees.
    chex.assert_trees_all_close(batched, model(obs[:32], mask[:32]), rtol=1e-6)
    act = bc.bc_action_fn(model)
    chex.assert_shape(act(obs[0], mask[0]), ())
    sample = bc.bc_action_fn(model, sample=True)
    chex.assert_shape(sample(jax.random.key(0), obs[:5], mask[:5]), (5,))


def test_checkpoint_round_trip(tmp_path, small_run, small_demos):
    model, _ = small_run
    obs, _, mask, _ = small_demos
    bc.save_bc(model, SMALL, tmp_path / "ckpt")
    assert sorted(os.listdir(tmp_path / "ckpt")) == ["config.json", "params.npz"]
    loaded, config = bc.load_bc(tmp_path / "ckpt")
    assert config == SMALL
    np.testing.assert_array_equal(
        np.asarray(_logits(loaded, obs, mask)), np.asarray(_logits(model, obs, mask))
    )
    np.testing.assert_array_equal(loaded.obs_std[...], model.obs_std[...])
    meta = json.loads((tmp_path / "ckpt" / "config.json").read_text())
    assert meta["in_features"] == D
    # Overwriting in place leaves no temporary files behind.
    bc.save_bc(loaded, config, tmp_path / "ckpt")
    assert sorted(os.listdir(tmp_path / "ckpt")) == ["config.json", "params.npz"]


def test_early_stopping_restores_the_best_epoch(small_demos):
    # A high learning rate without dropout overfits 600 timesteps quickly.
    config = dataclasses.replace(SMALL, dropout=0.0, learning_rate=3e-2, max_epochs=200, patience=4)
    model, history = bc.train_bc(*small_demos, config)
    epochs, best = history["epochs"], history["best_epoch"]
    assert epochs < config.max_epochs, "expected early stopping"
    assert epochs == best + config.patience + 1
    assert best == int(np.argmin(history["val_loss"]))
    assert history["val_loss"][-1] > history["val_loss"][best]
    # The returned model is the best-epoch checkpoint, not the last epoch's weights.
    obs, actions, mask, episode_ids = small_demos
    _, val_idx = bc.split_episodes(episode_ids, config.val_fraction, config.seed)
    loss = jax.jit(lambda z, y: optax.softmax_cross_entropy_with_integer_labels(z, y).mean())
    val_loss = loss(_logits(model, obs[val_idx], mask[val_idx]), actions[val_idx])
    np.testing.assert_allclose(val_loss, history["val_loss"][best], rtol=1e-4)


def test_epoch_limits_are_traced(small_demos, small_run):
    """Runs that differ from ``SMALL`` in their epoch limit and patience alone (within one
    ``epoch_capacity``) run the training program ``small_run`` compiled, and stop at the limits
    they were given."""
    assert bc.train.epoch_capacity(SMALL.max_epochs) == bc.train.epoch_capacity(300) == 512
    compiled = []
    listen = lambda event, seconds, **kw: compiled.append(kw.get("fun_name"))
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        _, capped = bc.train_bc(*small_demos, dataclasses.replace(SMALL, max_epochs=7))
        overfit = dataclasses.replace(SMALL, dropout=0.0, learning_rate=3e-2, patience=1)
        _, impatient = bc.train_bc(*small_demos, overfit)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert "jit(run)" not in compiled and "jit(init)" not in compiled
    assert capped["epochs"] == 7 and capped["val_loss"].shape == (7,)
    _, history = small_run
    np.testing.assert_array_equal(capped["val_loss"], history["val_loss"][:7])
    assert impatient["epochs"] == impatient["best_epoch"] + 2 < SMALL.max_epochs


def test_same_seed_gives_identical_params(small_demos, small_run):
    model, history = small_run
    again, history_again = bc.train_bc(*small_demos, SMALL)
    chex.assert_trees_all_equal(nnx.state(model), nnx.state(again))
    np.testing.assert_array_equal(history["val_loss"], history_again["val_loss"])
    other, _ = bc.train_bc(*small_demos, dataclasses.replace(SMALL, seed=1))
    assert not np.array_equal(model.head.kernel[...], other.head.kernel[...])


REDUCED_GRID = bc.BCGrid(dropout=(0.0, 0.3), learning_rate=(3e-3, 3e-4), width=(32,), depth=(1, 2))


def test_vmapped_grid_equals_one_by_one(small_demos):
    base = dataclasses.replace(SMALL, max_epochs=25)
    vmapped = bc.grid_search(*small_demos, REDUCED_GRID, base, vectorized=True, progress=False)
    looped = bc.grid_search(*small_demos, REDUCED_GRID, base, vectorized=False, progress=False)
    assert len(vmapped.table) == len(looped.table) == 8
    for v, lo in zip(vmapped.table, looped.table):
        assert {k: v[k] for k in ("dropout", "learning_rate", "width", "depth", "epochs")} == {
            k: lo[k] for k in ("dropout", "learning_rate", "width", "depth", "epochs")
        }
        np.testing.assert_allclose(v["val_loss"], lo["val_loss"], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(v["train_loss"], lo["train_loss"], rtol=1e-4, atol=1e-6)
    assert vmapped.config == looped.config
    chex.assert_trees_all_close(
        nnx.state(vmapped.model), nnx.state(looped.model), rtol=1e-4, atol=1e-5
    )
    # A vmapped member also equals the stand-alone training of its configuration.
    model, history = bc.train_bc(*small_demos, vmapped.config)
    assert history["epochs"] == vmapped.best["epochs"]
    chex.assert_trees_all_close(nnx.state(model), nnx.state(vmapped.model), rtol=1e-4, atol=1e-5)


def test_grid_selects_lowest_validation_loss(small_demos):
    base = dataclasses.replace(SMALL, max_epochs=25)
    result = bc.grid_search(*small_demos, REDUCED_GRID, base, progress=False)
    losses = [row["val_loss"] for row in result.table]
    assert result.best["val_loss"] == min(losses)
    assert set(result.table[0]) >= {
        "dropout",
        "learning_rate",
        "width",
        "depth",
        "val_loss",
        "val_accuracy",
        "train_loss",
        "epochs",
    }
    assert dataclasses.asdict(result.config).items() <= result.best.items()


def test_grid_none_trains_the_base_config(small_demos, small_run):
    result = bc.grid_search(*small_demos, grid="none", base=SMALL, progress=False)
    assert len(result.table) == 1 and result.config == SMALL
    chex.assert_trees_all_equal(nnx.state(result.model), nnx.state(small_run[0]))


def _corrupt(demos, field, how):
    obs, actions, mask, episode_ids = (np.array(a) for a in demos)
    if how == "nan":
        obs[3, 2] = np.nan
    elif how == "inf":
        obs[0, 0] = np.inf
    elif how == "1d":
        obs = obs[:, 0]
    elif how == "int_obs":
        obs = obs.astype(np.int32)
    elif how == "too_big":
        actions[5] = A
    elif how == "negative":
        actions[5] = -1
    elif how == "float_actions":
        actions = actions.astype(np.float32)
    elif how == "short_actions":
        actions = actions[:-1]
    elif how == "mask_shape":
        mask = mask[:, :-1]
    elif how == "mask_dtype":
        mask = mask.astype(np.int8)
    elif how == "demo_masked":
        mask[7, actions[7]] = False
    elif how == "one_episode":
        episode_ids = np.zeros_like(episode_ids)
    elif how == "episode_shape":
        episode_ids = episode_ids[:, None]
    return obs, actions, mask, episode_ids


@pytest.mark.parametrize(
    "field,how",
    [
        ("obs", "nan"),
        ("obs", "inf"),
        ("obs", "1d"),
        ("obs", "int_obs"),
        ("actions", "too_big"),
        ("actions", "negative"),
        ("actions", "float_actions"),
        ("actions", "short_actions"),
        ("mask", "mask_shape"),
        ("mask", "mask_dtype"),
        ("mask", "demo_masked"),
        ("episode_ids", "one_episode"),
        ("episode_ids", "episode_shape"),
    ],
)
def test_bad_inputs_raise_naming_the_field(small_demos, field, how):
    bad = _corrupt(small_demos, field, how)
    with pytest.raises(ValueError, match=rf"^{field}:"):
        bc.train_bc(*bad, SMALL)
    with pytest.raises(ValueError, match=rf"^{field}:"):
        bc.grid_search(*bad, grid="none", base=SMALL, progress=False)


@pytest.mark.parametrize(
    "field,value",
    [("dropout", 1.0), ("learning_rate", 0.0), ("width", 0), ("val_fraction", 1.0)],
)
def test_bad_config_raises_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        bc.BCConfig(**{field: value})


def test_masked_logits_and_dropout_helpers():
    logits = jnp.arange(7.0)
    mask = jnp.array([True, False, True, False, False, False, False])
    out = bc.masked_logits(logits, mask)
    assert int(jnp.argmax(out)) == 2
    x = jnp.ones((1000,))
    np.testing.assert_array_equal(bc.dropout(x, 0.3, None), x)
    np.testing.assert_array_equal(bc.dropout(x, 0.0, jax.random.key(0)), x)
    dropped = bc.dropout(x, 0.5, jax.random.key(0))
    assert set(np.unique(np.asarray(dropped))) <= {0.0, 2.0}
    assert 0.4 < float(jnp.mean(dropped == 0)) < 0.6
    # Drawn flat, the mask is JAX's draw of the activations' shape, bit for bit.
    h = jax.random.normal(jax.random.key(1), (16, 9))
    keep = jax.random.bernoulli(jax.random.key(2), 0.7, h.shape)
    np.testing.assert_array_equal(
        bc.dropout(h, 0.3, jax.random.key(2)), jnp.where(keep, h / 0.7, 0.0)
    )
