"""The modular-IRL likelihood: shapes, a reference implementation, gradients, bad input, edges."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from excavator_jax.irl.dataset import OBJECTS, FeatureDataset
from excavator_jax.irl.likelihood import (
    MASKED_LOGIT,
    design_tensor,
    log_likelihood_fn,
    log_policy,
    make_log_likelihood,
    masked_log_softmax,
    q_values,
    validate_theta,
)
from excavator_jax.irl.modules import Module, default_modules
from excavator_jax.irl.synthetic import SyntheticConfig, synthetic_dataset

TRUE = {"r": jnp.array([0.3, 0.7]), "gamma": jnp.array([0.6, 0.8]), "eta": jnp.array(0.1)}
SMALL = SyntheticConfig(episodes=5, steps=8, max_pad=3)


def _theta(r, gamma, eta=0.1):
    return {"r": jnp.asarray(r), "gamma": jnp.asarray(gamma), "eta": jnp.asarray(eta)}


@pytest.fixture(scope="module")
def dataset():
    return synthetic_dataset(jax.random.key(0), TRUE, default_modules(), SMALL)


@pytest.fixture(scope="module")
def design(dataset):
    return design_tensor(dataset)


@pytest.fixture(scope="module")
def jitted_log_policy():
    return jax.jit(log_policy)


def test_design_shapes(dataset, design):
    m = int(np.asarray(dataset.valid).sum())
    a = SMALL.actions
    # Pairs: (obstacle avoidance, rock), (obstacle avoidance, rover), (targeted placement, dump).
    chex.assert_shape(design.dist, (3, a, m))
    assert design.owner == (0, 0, 1)
    chex.assert_shape(design.unit_reward, (2,))
    chex.assert_shape([design.bias, design.actions_onehot], (a, m))
    chex.assert_shape(design.allowed, (m, a))
    np.testing.assert_array_equal(design.unit_reward, [-1.0, 1.0])
    np.testing.assert_array_equal(np.asarray(design.actions_onehot).sum(0), 1.0)
    allowed = np.asarray(dataset.allowed)[dataset.valid].T
    bias = np.asarray(design.bias)
    np.testing.assert_array_equal(bias[allowed], 0.0)
    np.testing.assert_allclose(bias[~allowed], MASKED_LOGIT, rtol=1e-6)


def test_design_gathers_the_right_distances(dataset, design):
    valid = np.asarray(dataset.valid)
    mask = np.asarray(dataset.allowed)[valid]
    temporal = np.asarray(dataset.temporal)[valid]
    spatial = np.asarray(dataset.spatial)[valid]
    rock, rover, dump = (OBJECTS.index(o) for o in ("rock", "rover", "dump"))
    d = np.asarray(design.dist)
    np.testing.assert_allclose(d[0].T, np.where(mask, temporal[..., rock], 0))
    np.testing.assert_allclose(d[1].T, np.where(mask, temporal[..., rover], 0))
    np.testing.assert_allclose(d[2].T, np.where(mask, spatial[..., dump], 0))


def test_q_values_match_a_direct_loop(design):
    r, g = np.asarray(TRUE["r"]), np.asarray(TRUE["gamma"])
    q = np.asarray(
        q_values(TRUE["r"], jnp.log(TRUE["gamma"]), design.dist, design.owner, design.unit_reward)
    )
    d = np.asarray(design.dist, np.float64)
    expected = -r[0] * (g[0] ** d[0] + g[0] ** d[1]) + r[1] * g[1] ** d[2]
    np.testing.assert_allclose(q, expected, rtol=1e-5, atol=1e-6)


def test_masked_log_softmax_normalises_over_allowed_actions():
    logits = jnp.array([[1.0, 2.0, 3.0], [0.5, -1.0, 4.0]])
    mask = jnp.array([[True, False, True], [False, False, True]])
    out = np.asarray(masked_log_softmax(logits, mask))
    expected = np.log(np.exp([1.0, 3.0]) / np.exp([1.0, 3.0]).sum())
    np.testing.assert_allclose(out[0, [0, 2]], expected, rtol=1e-5)
    np.testing.assert_allclose(out[1, 2], 0.0, atol=1e-7)
    assert np.all(out[~np.asarray(mask)] < -1e29)


def test_log_policy_normalises_over_allowed_actions(design, jitted_log_policy):
    logp = np.asarray(jitted_log_policy(TRUE, design))
    chex.assert_shape(logp, design.allowed.shape)
    mask = np.asarray(design.allowed)
    assert np.all(np.isneginf(logp[~mask]))
    np.testing.assert_allclose(np.exp(np.where(mask, logp, -np.inf)).sum(-1), 1.0, rtol=1e-5)


def test_log_likelihood_matches_the_log_policy(design, jitted_log_policy):
    onehot = np.asarray(design.actions_onehot).T > 0
    ref = float(jnp.sum(jnp.where(onehot, jitted_log_policy(TRUE, design), 0)))
    np.testing.assert_allclose(float(log_likelihood_fn(design)(TRUE)), ref, rtol=1e-5)


def test_gradient_matches_central_differences_in_x64(dataset):
    with jax.enable_x64(True):
        design = design_tensor(dataset)
        assert design.dist.dtype == jnp.float64
        f = jax.jit(log_likelihood_fn(design))
        params = _theta([0.35, 0.65], [0.55, 0.85], 0.12)
        grad = jax.grad(f)(params)
        h = 1e-6
        for name in ("r", "gamma", "eta"):
            base = np.asarray(params[name], np.float64)
            for idx in np.ndindex(base.shape):
                step = np.zeros_like(base)
                step[idx] = h
                up = f({**params, name: jnp.asarray(base + step)})
                down = f({**params, name: jnp.asarray(base - step)})
                fd = float(up - down) / (2 * h)
                ad = float(np.asarray(grad[name])[idx])
                assert abs(ad - fd) <= 1e-5 * max(abs(fd), 1.0), (name, idx, ad, fd)
    assert jnp.ones(1).dtype == jnp.float32  # x64 restored


def test_log_likelihood_does_not_retrace(design):
    f = log_likelihood_fn(design)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def value_and_grad(params):
        return jax.value_and_grad(f)(params)

    for r0 in (0.2, 0.4, 0.6):
        value_and_grad(_theta([r0, 1 - r0], [0.5, 0.7], 0.15))


def test_a_design_is_laid_out_and_padded_on_the_host(dataset, design):
    """Neither the layout nor the padding compiles a program: a fit's setup compiled a dozen
    small ones per data set size, eagerly. The padded design's likelihood is the design's."""
    from excavator_jax.core.compile_budget import CompileBudget
    from excavator_jax.irl.likelihood import pad_design

    with CompileBudget() as budget:
        again = design_tensor(dataset)
        padded = pad_design(again, again.dist.shape[-1] + 13)
    assert budget.programs == 0
    np.testing.assert_array_equal(np.asarray(again.dist), np.asarray(design.dist))
    assert padded.dist.shape[-1] == design.dist.shape[-1] + 13
    theta = _theta([0.3, 0.7], [0.5, 0.8], 0.2)
    f, g = log_likelihood_fn(design), log_likelihood_fn(padded)
    np.testing.assert_allclose(float(g(theta)), float(f(theta)), rtol=1e-6)


@settings(max_examples=20, deadline=None)
@given(
    r0=st.floats(0.0, 1.0),
    gammas=st.tuples(st.floats(1e-4, 1 - 1e-4), st.floats(1e-4, 1 - 1e-4)),
    eta=st.floats(0.02, 2.0),
)
def test_log_likelihood_is_a_negative_finite_number(design, jitted_log_policy, r0, gammas, eta):
    params = _theta([r0, 1 - r0], list(gammas), eta)
    logp = np.asarray(jitted_log_policy(params, design))
    allowed = np.asarray(design.allowed)
    # Log-probabilities are <= 0 up to float32 rounding of Q / eta (|Q / eta| <= 100 here).
    assert np.all(np.isfinite(logp[allowed])) and np.all(logp[allowed] <= 5e-5)


# ---- bad input ---------------------------------------------------------------------------------


def _edit(dataset, **changes):
    arrays = {k: None if v is None else np.array(v) for k, v in dataset._asdict().items()}
    return arrays, lambda: FeatureDataset(**arrays)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_feature_names_episode_and_timestep(dataset, value):
    arrays, build = _edit(dataset)
    arrays["allowed"][1, 2, 3] = True
    arrays["temporal"][1, 2, 3, OBJECTS.index("rover")] = value
    with pytest.raises(ValueError, match=r"episode 1, timestep 2, action 3"):
        design_tensor(build())


def test_negative_distance_is_rejected(dataset):
    arrays, build = _edit(dataset)
    arrays["allowed"][0, 1, 4] = True
    arrays["spatial"][0, 1, 4, OBJECTS.index("dump")] = -0.5
    with pytest.raises(ValueError, match=r"negative.*episode 0, timestep 1, action 4"):
        design_tensor(build())


def test_non_finite_feature_on_padding_or_masked_action_is_ignored(dataset):
    arrays, build = _edit(dataset)
    arrays["valid"][2, -1] = False
    arrays["spatial"][2, -1] = np.nan
    e, t = 0, 0
    a = (
        int(np.flatnonzero(~arrays["allowed"][e, t])[0])
        if (~arrays["allowed"][e, t]).any()
        else None
    )
    if a is None:
        arrays["allowed"][e, t, (arrays["actions"][e, t] + 1) % SMALL.actions] = False
        a = (arrays["actions"][e, t] + 1) % SMALL.actions
    arrays["temporal"][e, t, a] = np.inf
    design = design_tensor(build())
    assert np.isfinite(float(log_likelihood_fn(design)(TRUE)))


def test_all_actions_masked_names_episode_and_timestep(dataset):
    arrays, build = _edit(dataset)
    arrays["allowed"][3, 4] = False
    with pytest.raises(ValueError, match=r"episode 3, timestep 4 .*all of its actions are masked"):
        design_tensor(build())


def test_forbidden_demonstrated_action_names_episode_timestep_action(dataset):
    arrays, build = _edit(dataset)
    arrays["actions"][2, 1] = 5
    arrays["allowed"][2, 1] = True
    arrays["allowed"][2, 1, 5] = False
    with pytest.raises(ValueError, match=r"action 5 at episode 2, timestep 1 is forbidden"):
        design_tensor(build())


def test_out_of_range_action_is_rejected(dataset):
    arrays, build = _edit(dataset)
    arrays["actions"][0, 0] = SMALL.actions
    with pytest.raises(ValueError, match=r"out of range"):
        design_tensor(build())


def test_mismatched_shapes_are_rejected(dataset):
    arrays, build = _edit(dataset)
    arrays["allowed"] = arrays["allowed"][:, :, :-1]
    with pytest.raises(ValueError, match="allowed"):
        design_tensor(build())


@pytest.mark.parametrize(
    ("theta", "name"),
    [
        (_theta([0.6, 0.6], [0.5, 0.5]), "simplex"),
        (_theta([1.2, -0.2], [0.5, 0.5]), r"theta\['r'\]"),
        (_theta([np.nan, 0.5], [0.5, 0.5]), r"theta\['r'\]"),
        (_theta([0.5, 0.5], [0.0, 0.5]), r"theta\['gamma'\]"),
        (_theta([0.5, 0.5], [0.5, 1.0]), r"theta\['gamma'\]"),
        (_theta([0.5, 0.5], [0.5, 0.5], 0.0), r"theta\['eta'\]"),
        (_theta([0.5, 0.5], [0.5, 0.5], -1.0), r"theta\['eta'\]"),
        (_theta([0.5, 0.5], [0.5, 0.5], np.inf), r"theta\['eta'\]"),
        (_theta([0.3, 0.3, 0.4], [0.5, 0.5]), r"theta\['r'\].*shape"),
        (_theta([0.5, 0.5], [0.5]), r"theta\['gamma'\].*shape"),
        (_theta([0.5, 0.5], [0.5, 0.5], [0.1]), r"theta\['eta'\].*scalar"),
    ],
)
def test_theta_outside_its_domain_raises(design, theta, name):
    with pytest.raises(ValueError, match=name):
        log_likelihood_fn(design)(theta)


def test_missing_param_raises():
    with pytest.raises(ValueError, match="missing"):
        validate_theta({"r": jnp.array([1.0]), "gamma": jnp.array([0.5])}, 1)


# ---- numerical robustness --------------------------------------------------------------------


@pytest.fixture(scope="module")
def value_and_grad_fn():
    """One jitted value-and-gradient for every robustness case (the design is an argument)."""
    from excavator_jax.irl.likelihood import log_likelihood_from_log_gamma

    def f(params, design):
        return log_likelihood_from_log_gamma(
            params["r"], jnp.log(params["gamma"]), params["eta"], design
        )

    return jax.jit(jax.value_and_grad(f))


def _assert_finite(value_and_grad_fn, params, design):
    validate_theta(params, 2)
    value, grad = value_and_grad_fn(params, design)
    assert np.isfinite(float(value))
    for leaf in jax.tree.leaves(grad):
        assert np.all(np.isfinite(np.asarray(leaf)))
    return float(value), grad


@pytest.mark.parametrize("gamma", [1e-6, 1 - 1e-6])
def test_finite_for_extreme_gamma(design, value_and_grad_fn, gamma):
    _assert_finite(value_and_grad_fn, _theta([0.4, 0.6], [gamma, gamma]), design)


@pytest.mark.parametrize("r", [[1.0, 0.0], [0.0, 1.0]])
def test_finite_at_simplex_corners(design, value_and_grad_fn, r):
    _assert_finite(value_and_grad_fn, _theta(r, [0.6, 0.8]), design)


@pytest.mark.parametrize("distance", [0.0, 1e4])
@pytest.mark.parametrize("gamma", [1e-6, 0.5, 1 - 1e-6])
def test_finite_for_extreme_distances(dataset, value_and_grad_fn, distance, gamma):
    arrays, build = _edit(dataset)
    arrays["spatial"][...] = distance
    arrays["temporal"][:, ::2] = distance
    _assert_finite(value_and_grad_fn, _theta([0.5, 0.5], [gamma, gamma]), design_tensor(build()))


def test_single_allowed_action_contributes_nothing(dataset, value_and_grad_fn):
    arrays, build = _edit(dataset)
    arrays["allowed"][...] = False
    np.put_along_axis(arrays["allowed"], arrays["actions"][..., None], True, axis=-1)
    value, grad = _assert_finite(value_and_grad_fn, TRUE, design_tensor(build()))
    assert value == 0.0
    for leaf in jax.tree.leaves(grad):
        np.testing.assert_array_equal(np.asarray(leaf), 0.0)


def test_single_allowed_action_in_one_row(dataset, value_and_grad_fn):
    arrays, build = _edit(dataset)
    arrays["allowed"][0, 0] = False
    arrays["allowed"][0, 0, arrays["actions"][0, 0]] = True
    _assert_finite(value_and_grad_fn, TRUE, design_tensor(build()))


#: gamma at the ends of float32's open unit interval: the smallest normal number, a tiny one, and
#: the largest float32 below 1.
EDGE_GAMMAS = (
    float(np.finfo(np.float32).tiny),
    1e-30,
    float(np.nextafter(np.float32(1), np.float32(0))),
)


def _edge_design(dataset, case):
    """The dataset with every distance 0 or 1e30 m, or with one allowed action per timestep."""
    arrays, build = _edit(dataset)
    if case in ("zero", "huge"):
        arrays["spatial"][...] = arrays["temporal"][...] = 0.0 if case == "zero" else 1e30
    elif case == "single":
        arrays["allowed"][...] = False
        np.put_along_axis(arrays["allowed"], arrays["actions"][..., None], True, axis=-1)
    return design_tensor(build())


@pytest.mark.parametrize("case", ["as drawn", "zero", "huge", "single"])
def test_finite_at_float32_edges_of_gamma_and_simplex_corners(dataset, value_and_grad_fn, case):
    design = _edge_design(dataset, case)
    for gamma in EDGE_GAMMAS:
        for r in ([1.0, 0.0], [0.0, 1.0]):
            value, grad = _assert_finite(value_and_grad_fn, _theta(r, [gamma, gamma]), design)
            if case == "single":  # every timestep is certain: log L = 0, flat in every parameter
                # (up to float32 rounding: the sum of z over rows minus the sum of their log-sum-exp)
                np.testing.assert_allclose(value, 0.0, atol=1e-6)
                for leaf in jax.tree.leaves(grad):
                    np.testing.assert_allclose(np.asarray(leaf), 0.0, atol=1e-6)


@pytest.fixture(scope="module")
def posterior_value_and_grad():
    """``(position, design) -> (value, gradient)`` of the log posterior, the design an argument
    (as the sampler takes it): one program per position's shape, for every design."""
    from excavator_jax.irl.inference import log_posterior_fn

    return jax.jit(jax.value_and_grad(log_posterior_fn(None)))


@pytest.mark.parametrize("case", ["as drawn", "zero", "huge", "single"])
def test_log_posterior_finite_at_extreme_unconstrained_positions(
    dataset, posterior_value_and_grad, case
):
    """What NUTS differentiates: gamma = sigmoid(+-100) (within 1e-43 of 0 or 1) and r_logits
    of +-100 (r at a corner to float32 precision), with eta fixed and sampled."""
    design = _edge_design(dataset, case)
    for z in (-100.0, 100.0):
        for r_logit in (-100.0, 100.0):
            for sample_eta in (False, True):
                position = {"r_logits": jnp.array([r_logit]), "gamma_logit": jnp.array([z, -z])}
                if sample_eta:
                    position["log_eta"] = jnp.float32(-4.0)
                value, grad = posterior_value_and_grad(position, design)
                assert np.isfinite(float(value)), (z, r_logit, sample_eta)
                for leaf in jax.tree.leaves(grad):
                    assert np.all(np.isfinite(np.asarray(leaf))), (z, r_logit, sample_eta)


# ---- make_log_likelihood --------------------------------------------------------------------


def test_make_log_likelihood_from_features(dataset, design):
    f = make_log_likelihood(dataset)
    np.testing.assert_allclose(float(f(TRUE)), float(log_likelihood_fn(design)(TRUE)), rtol=1e-6)


def test_make_log_likelihood_takes_features_only():
    with pytest.raises(TypeError, match="FeatureDataset"):
        make_log_likelihood("some demos", [*default_modules()])


def test_user_defined_module(dataset):
    modules = (*default_modules(), Module("rover_following", ("rover",), 1.0, "spatial"))
    design = design_tensor(dataset, modules)
    chex.assert_shape(design.dist, (4, SMALL.actions, design.allowed.shape[0]))
    assert design.owner == (0, 0, 1, 2)
    params = _theta([0.2, 0.5, 0.3], [0.6, 0.8, 0.7])
    assert np.isfinite(float(log_likelihood_fn(design)(params)))
