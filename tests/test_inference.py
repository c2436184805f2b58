"""Inference: coordinates and Jacobians, the prior pushforward, diagnostics, posterior recovery."""

import json

import chex
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from excavator_jax.irl.inference import (
    FitResult,
    Prior,
    build_sampler,
    coordinates_of,
    data_info,
    ess_bulk,
    fit_map,
    fit_nuts,
    fit_to_json,
    log_jacobian,
    log_posterior_fn,
    log_prior_fn,
    plot_traces,
    prior_starts,
    rhat,
    run_nuts,
    run_sampler,
    summarize,
    theta_from_json,
    to_constrained,
    to_unconstrained,
    write_fit,
)
from excavator_jax.irl.inference.records import DIAGNOSTICS, TIMING
from excavator_jax.irl.likelihood import design_tensor
from excavator_jax.irl.modules import Module, default_modules
from excavator_jax.irl.synthetic import SyntheticConfig, synthetic_dataset

TRUE = {"r": jnp.array([0.3, 0.7]), "gamma": jnp.array([0.6, 0.8]), "eta": jnp.array(0.1)}


# ---- coordinates -------------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    logits=st.lists(st.floats(-5, 5), min_size=2, max_size=2),
    gamma_logit=st.lists(st.floats(-6, 6), min_size=3, max_size=3),
    log_eta=st.floats(-4, 2),
)
def test_round_trip(logits, gamma_logit, log_eta):
    z = {
        "r_logits": jnp.asarray(logits),
        "gamma_logit": jnp.asarray(gamma_logit),
        "log_eta": jnp.asarray(log_eta),
    }
    theta = to_constrained(z)
    np.testing.assert_allclose(float(theta["r"].sum()), 1.0, rtol=1e-6)
    back = to_unconstrained(theta, sample_eta=True)
    for k, value in z.items():
        np.testing.assert_allclose(back[k], value, atol=2e-3)


@settings(max_examples=25, deadline=None)
@given(
    r0=st.floats(0.01, 0.99),
    gamma=st.lists(st.floats(0.05, 0.9999), min_size=2, max_size=2),
    log_eta=st.floats(-9, 1),
)
def test_contrast_coordinates_round_trip(r0, gamma, log_eta):
    theta = {
        "r": jnp.array([r0, 1 - r0]),
        "gamma": jnp.asarray(gamma),
        "eta": jnp.exp(jnp.float32(log_eta)),
    }
    z = to_unconstrained(theta, coordinates="contrast")
    assert set(z) == {"log_contrast", "gamma_logit"} and coordinates_of(z) == "contrast"
    back = to_constrained(z)
    np.testing.assert_allclose(back["r"], theta["r"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(back["gamma"], theta["gamma"], rtol=1e-5)
    np.testing.assert_allclose(back["eta"], theta["eta"], rtol=1e-4)


def test_both_coordinates_give_the_same_log_posterior_of_theta():
    """Same θ, same data: the log posteriors differ by exactly the difference of log-Jacobians."""
    data = synthetic_dataset(jax.random.key(2), TRUE, default_modules(), SyntheticConfig(10, 10))
    f = jax.jit(log_posterior_fn(design_tensor(data)))
    g = jax.jit(log_posterior_fn(design_tensor(data), jacobian=False))
    theta = {"r": jnp.array([0.2, 0.8]), "gamma": jnp.array([0.9, 0.98]), "eta": 0.02}
    contrast = to_unconstrained(theta, coordinates="contrast")
    logit = to_unconstrained(theta, sample_eta=True)
    np.testing.assert_allclose(float(g(contrast)), float(g(logit)), rtol=1e-5)
    np.testing.assert_allclose(
        float(f(contrast) - log_jacobian(contrast)),
        float(f(logit) - log_jacobian(logit)),
        rtol=1e-5,
    )


def test_fixed_eta_comes_from_the_argument():
    z = {"r_logits": jnp.zeros(1), "gamma_logit": jnp.zeros(2)}
    assert float(to_constrained(z, eta=0.25)["eta"]) == 0.25
    assert "log_eta" not in to_unconstrained(to_constrained(z))


def test_log_jacobian_matches_slogdet_of_jacfwd():
    with jax.enable_x64(True):
        z = {
            "r_logits": jnp.array([0.3, -1.2, 0.8]),
            "gamma_logit": jnp.array([-2.0, 0.1, 1.5, 3.0]),
            "log_eta": jnp.array(-1.7),
        }

        def simplex(x):  # R^{N-1} -> first N-1 weights: a square, invertible map
            return to_constrained({**z, "r_logits": x})["r"][:-1]

        def gamma(x):
            return to_constrained({**z, "gamma_logit": x})["gamma"]

        def eta(x):
            return to_constrained({**z, "log_eta": x[0]})["eta"][None]

        @jax.jit
        def logdets(z):
            return [
                jnp.linalg.slogdet(jax.jacfwd(simplex)(z["r_logits"]))[1],
                jnp.linalg.slogdet(jax.jacfwd(gamma)(z["gamma_logit"]))[1],
                jnp.linalg.slogdet(jax.jacfwd(eta)(z["log_eta"][None]))[1],
            ]

        parts = logdets(z)
        without_eta = {k: v for k, v in z.items() if k != "log_eta"}
        ours = jax.jit(lambda z, w: (log_jacobian(z), log_jacobian(w)))(z, without_eta)
        np.testing.assert_allclose(float(ours[0]), float(sum(parts)), rtol=1e-12)
        np.testing.assert_allclose(float(ours[1]), float(parts[0] + parts[1]), rtol=1e-12)


def test_contrast_log_jacobian_matches_slogdet_of_jacfwd():
    """z = (log_contrast, gamma_logit) -> (r_1..r_{N-1}, gamma, eta): a square map of 2N numbers."""
    with jax.enable_x64(True):
        z = {
            "log_contrast": jnp.array([0.3, -1.2, 0.8, 2.0]),
            "gamma_logit": jnp.array([-2.0, 0.1, 5.5, 9.0]),
        }
        flat, unravel = jax.flatten_util.ravel_pytree(z)

        def theta(x):
            t = to_constrained(unravel(x))
            return jnp.concatenate([t["r"][:-1], t["gamma"], t["eta"][None]])

        expected = np.linalg.slogdet(np.asarray(jax.jit(jax.jacfwd(theta))(flat)))[1]
        np.testing.assert_allclose(float(log_jacobian(z)), float(expected), rtol=1e-10)


@pytest.mark.parametrize(("field", "value"), [("alpha", 0.0), ("gamma_b", -1.0), ("eta", np.nan)])
def test_invalid_prior(field, value):
    with pytest.raises(ValueError, match=field):
        Prior(**{field: value})


def test_prior_pushforward_matches_dirichlet_beta_lognormal(coordinates="contrast"):
    """NUTS on the unconstrained prior alone must reproduce the constrained prior's moments
    (the logit coordinates' Jacobian is checked exactly above, against slogdet)."""
    prior = Prior(alpha=2.0, gamma_a=2.0, gamma_b=3.0, eta_log_mean=-2.0, eta_log_std=0.5)
    n, chains = 3, 2
    theta = {"r": jnp.full((chains, n), 1 / n), "gamma": jnp.full((chains, n), 0.4)}
    init = to_unconstrained(
        {**theta, "eta": jnp.full((chains,), 0.135)}, True, coordinates=coordinates
    )
    trace = run_nuts(log_prior_fn(prior), jax.random.key(3), init, warmup=200, samples=1500)
    theta = jax.vmap(jax.vmap(to_constrained))(trace.position)
    r = np.asarray(theta["r"]).reshape(-1, n)
    g = np.asarray(theta["gamma"]).reshape(-1, n)
    log_eta = np.log(np.asarray(theta["eta"]).ravel())
    a0 = n * prior.alpha  # Dirichlet(2, 2, 2): mean 1/3, var (1/3)(2/3)/(a0 + 1)
    np.testing.assert_allclose(r.mean(0), 1 / n, atol=0.03)
    np.testing.assert_allclose(r.var(0), (1 / n) * (1 - 1 / n) / (a0 + 1), rtol=0.25)
    a, b = prior.gamma_a, prior.gamma_b  # Beta(2, 3): mean 0.4, var 0.04
    np.testing.assert_allclose(g.mean(0), a / (a + b), atol=0.03)
    np.testing.assert_allclose(g.var(0), a * b / ((a + b) ** 2 * (a + b + 1)), rtol=0.25)
    np.testing.assert_allclose(log_eta.mean(), prior.eta_log_mean, atol=0.06)
    np.testing.assert_allclose(log_eta.std(), prior.eta_log_std, rtol=0.15)
    assert trace.is_divergent.sum() == 0


# ---- diagnostics -------------------------------------------------------------------------------


def test_rhat_and_ess_of_iid_chains():
    x = np.random.default_rng(0).normal(size=(4, 1000))
    assert rhat(x) < 1.01
    assert 0.8 * x.size < ess_bulk(x) < 1.25 * x.size


def test_rhat_flags_chains_with_shifted_means():
    x = np.random.default_rng(1).normal(size=(4, 500))
    x[3] += 3.0
    assert rhat(x) > 1.3  # rank normalisation compresses the shift; converged chains give < 1.01


def test_rhat_flags_chains_with_different_scales():
    """Only the folded (tail) R-hat sees equal means with unequal spreads."""
    x = np.random.default_rng(2).normal(size=(4, 1000))
    x[0] *= 4.0
    assert rhat(x) > 1.1


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_ess_of_ar1_chains(rho):
    rng = np.random.default_rng(3)
    chains, n = 4, 5000
    x = np.zeros((chains, n))
    x[:, 0] = rng.normal(size=chains) / np.sqrt(1 - rho**2)
    noise = rng.normal(size=(chains, n))
    for t in range(1, n):
        x[:, t] = rho * x[:, t - 1] + noise[:, t]
    expected = chains * n * (1 - rho) / (1 + rho)
    assert abs(ess_bulk(x) - expected) < 0.25 * expected


def test_constant_draws_give_nan():
    assert np.isnan(rhat(np.ones((2, 100))))
    assert np.isnan(ess_bulk(np.ones((2, 100))))


# ---- fitting -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recovery_data():
    config = SyntheticConfig(episodes=40, steps=50)
    return synthetic_dataset(jax.random.key(11), TRUE, default_modules(), config)


@pytest.fixture(scope="module")
def fit(recovery_data):
    """The default fit: eta sampled, contrast coordinates, Laplace warm-up, prior-drawn starts.
    The sizes are ``reproduce --quick``'s (2 chains, 200 warm-up iterations, 200 draws): its
    fit's design has this one's bucket, so the two fits run one warm-up and one sampling
    program."""
    return fit_nuts(recovery_data, chains=2, warmup=200, samples=200, seed=1, progress=False)


def test_fit_result_shapes(fit):
    assert isinstance(fit, FitResult)
    assert set(fit.samples) == {"r", "gamma", "eta"}
    chex.assert_shape([fit.samples["r"], fit.samples["gamma"]], (2, 200, 2))
    chex.assert_shape(fit.samples["eta"], (2, 200))
    np.testing.assert_allclose(fit.samples["r"].sum(-1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(fit.theta["r"].sum(), 1.0, rtol=1e-12)
    for key in ("rhat_max", "ess_bulk_min", "divergences", "chains", "warmup", "samples"):
        assert key in fit.diagnostics
    assert fit.diagnostics["coordinates"] == "contrast"
    assert 0.5 < fit.diagnostics["acceptance"] <= 1.0
    assert 1 <= fit.diagnostics["steps_per_draw"] < 16  # a near-Gaussian posterior
    assert set(fit.timing) == {"features", "compile", "warmup", "draws", "sampling", "total"}
    assert fit.timing["total"] >= fit.timing["compile"] + fit.timing["sampling"]
    assert set(fit.trace.position) == {"log_contrast", "gamma_logit"}


def test_prior_starts_are_the_starts_fit_nuts_draws(fit, recovery_data):
    """A pipeline draws the starts before its data exist (``prior_starts``, what ``reproduce``
    does): the fit from them is the fit that draws them itself, draw for draw."""
    starts = prior_starts(1, 2, 2)
    assert set(starts) == set(fit.trace.position)
    given = fit_nuts(
        recovery_data, chains=2, warmup=200, samples=200, seed=1, progress=False, init=starts
    )
    for name, draws in fit.samples.items():
        np.testing.assert_array_equal(given.samples[name], draws, err_msg=name)
    other = prior_starts(2, 2, 2)
    assert not np.allclose(other["log_contrast"], starts["log_contrast"])


def test_host_conversion_matches_to_constrained(fit):
    theta = jax.vmap(jax.vmap(to_constrained))(fit.trace.position)
    for name in ("r", "gamma", "eta"):
        np.testing.assert_allclose(fit.samples[name], theta[name], rtol=2e-4)


def test_posterior_recovers_theta(fit):
    assert fit.diagnostics["rhat_max"] < 1.05
    assert fit.diagnostics["divergences"] == 0
    for name in ("r", "gamma", "eta"):
        s = fit.summary[name]
        truth = np.asarray(TRUE[name])
        assert np.all(s["q05"] <= truth) and np.all(truth <= s["q95"]), (name, s, truth)
        assert np.all(s["q95"] - s["q05"] < 0.2)  # informative, not just wide


def test_fixed_eta_fit_recovers_theta(recovery_data):
    """``sample_eta=False`` (the command line's ``--fix-eta``): logit coordinates, eta given.
    The sizes are those of ``tests/test_recovery.py``'s fits (the same bucket): one warm-up and
    one sampling program for both."""
    fit = fit_nuts(
        recovery_data,
        chains=2,
        warmup=150,
        samples=150,
        seed=2,
        progress=False,
        sample_eta=False,
        prior=Prior(eta=0.1),
    )
    assert set(fit.samples) == {"r", "gamma"}
    assert float(fit.theta["eta"]) == 0.1
    assert fit.diagnostics["coordinates"] == "logit"
    for name in ("r", "gamma"):
        s = fit.summary[name]
        assert np.all(s["q05"] <= TRUE[name]) and np.all(TRUE[name] <= s["q95"]), name


def test_the_fit_agrees_with_the_previous_sampler(fit, recovery_data):
    """Same data, same prior: the default (contrast coordinates, Laplace warm-up, dense metric)
    and the previous sampler (logit coordinates, Stan window warm-up of 500, diagonal metric)
    give the same posterior means and 90 % intervals within Monte Carlo error."""
    old = fit_nuts(
        recovery_data,
        chains=2,
        warmup=500,
        samples=500,
        seed=3,
        progress=False,
        coordinates="logit",
        adaptation="window",
        dense_mass=False,
    )
    assert old.diagnostics["coordinates"] == "logit" and old.diagnostics["rhat_max"] < 1.05
    for name in ("r", "gamma", "eta"):
        a = fit.samples[name]
        sd = a.reshape(-1, *a.shape[2:]).std(0)
        se = np.sqrt(sd**2 / fit.summary[name]["ess_bulk"] + sd**2 / old.summary[name]["ess_bulk"])
        for stat in ("mean", "q05", "q95"):
            gap = np.abs(fit.summary[name][stat] - old.summary[name][stat])
            # quantiles have about twice the Monte Carlo error of the mean in the tails
            assert np.all(gap < (4 if stat == "mean" else 8) * se), (name, stat, gap, se)


def test_a_chain_started_on_the_ridge_leaves_it(fit, recovery_data):
    """The ridge r_2 ln(1/gamma_2) / eta = const as gamma_2 -> 1, eta -> 0 (where a NumPyro
    chain once froze): start every chain on it, with no mode search, and the chains come off
    it within the warm-up and agree. Its warm-up differs from the ``fit`` fixture's (no mode
    search), its sampling does not: it runs the sampling program the fixture compiled."""
    slope = float(TRUE["r"][1] * -np.log(TRUE["gamma"][1]) / TRUE["eta"])  # what the data fix
    gamma_2 = 0.99997
    r = np.array([0.004, 0.996])
    eta = r[1] * -np.log(gamma_2) / slope  # 1.9e-5
    theta = {"r": r, "gamma": np.array([0.6, gamma_2]), "eta": eta}
    ridge = to_unconstrained(
        {k: jnp.asarray(v, jnp.float32) for k, v in theta.items()}, coordinates="contrast"
    )
    init = jax.tree.map(lambda x: jnp.stack([x, x]), ridge)
    compiled = []
    listen = lambda event, seconds, **kw: compiled.append(kw.get("fun_name"))
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        fit = fit_nuts(
            recovery_data,
            chains=2,
            warmup=200,
            samples=200,
            seed=4,
            progress=False,
            init=init,
            mode_steps=0,
        )
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert "jit(_sample_program)" not in compiled
    assert fit.samples["gamma"][:, :, 1].max() < 0.99
    assert fit.samples["eta"].min() > 1e-2
    assert fit.diagnostics["rhat_max"] < 1.05 and fit.diagnostics["divergences"] == 0
    s = fit.summary["gamma"]
    assert s["q05"][1] <= TRUE["gamma"][1] <= s["q95"][1]


def test_one_compiled_sampler_serves_designs_of_one_shape(fit, recovery_data):
    """A second dataset padded to the first one's timesteps runs on the sampler the ``fit``
    fixture compiled for its bucket (the design is traced; the log-density and settings compare
    equal), and the padding leaves the log posterior as it was."""
    from excavator_jax.irl.likelihood import pad_design, pad_to_bucket

    other = synthetic_dataset(jax.random.key(12), TRUE, default_modules(), SyntheticConfig(30, 20))
    design, small = pad_to_bucket(design_tensor(recovery_data)), design_tensor(other)
    padded = pad_design(small, design.dist.shape[-1])
    f = log_posterior_fn(None)
    z = to_unconstrained(TRUE, coordinates="contrast")
    value = jax.jit(f)
    np.testing.assert_allclose(float(value(z, padded)), float(value(z, small)), rtol=1e-5)
    init = jax.tree.map(lambda x: jnp.stack([x, x]), z)
    means = []
    for data in (design, padded):
        sampler = build_sampler(f, init, data, warmup=200, samples=200, blocks=4)
        assert sampler.compile_s < 1.0  # found compiled, not compiled again
        means.append(run_sampler(sampler, jax.random.key(0), init, data).position["log_contrast"])
    assert np.isfinite(means).all() and not np.allclose(means[0], means[1])


def test_fits_of_one_bucket_share_one_compiled_sampler(fit, recovery_data):
    """``fit_nuts`` pads a design to a multiple of ``DESIGN_BUCKET`` timesteps: a data set of
    another length in the ``fit`` fixture's bucket runs on the sampler that fixture compiled, and
    the padding leaves the log posterior as it was."""
    from excavator_jax.irl.likelihood import DESIGN_BUCKET, pad_to_bucket

    other = synthetic_dataset(jax.random.key(13), TRUE, default_modules(), SyntheticConfig(30, 50))
    small, large = design_tensor(other), design_tensor(recovery_data)
    m, bucket = small.dist.shape[-1], fit.diagnostics["design_timesteps"]
    assert m != large.dist.shape[-1] and bucket % DESIGN_BUCKET == 0
    assert bucket - DESIGN_BUCKET < min(m, large.dist.shape[-1]) <= bucket
    f = jax.jit(log_posterior_fn(None))
    z = to_unconstrained(TRUE, coordinates="contrast")
    np.testing.assert_allclose(float(f(z, pad_to_bucket(small))), float(f(z, small)), rtol=1e-5)
    second = fit_nuts(other, chains=2, warmup=200, samples=200, seed=1, progress=False)
    assert second.diagnostics["design_timesteps"] == bucket
    assert second.timing["compile"] < 1.0  # found compiled, not compiled again
    assert second.diagnostics["rhat_max"] < 1.05


def _scaled_normal(position, data):
    """An axis-aligned 3-D Gaussian log-density of unequal scales (``data`` unused)."""
    del data
    return -0.5 * jnp.sum((position - jnp.array([0.0, 1.0, -1.0])) ** 2 * jnp.array([1, 4, 9]))


def test_sampler_lengths_are_traced_counts_within_one_capacity(monkeypatch):
    """Warm-ups and sampling blocks of other lengths within one ``length_capacity`` run the
    programs the first sampler compiled, and the capacity does not change the draws: a sampler
    compiled with the smallest capacities the lengths allow draws bitwise the same."""
    from excavator_jax.irl.inference import nuts

    init = jnp.array([[0.5, 0.5, 0.5], [-0.5, 0.0, 0.5]])
    settings = dict(mode_steps=0, dense_mass=False)
    build_sampler(_scaled_normal, init, warmup=30, samples=40, **settings)
    wide = build_sampler(_scaled_normal, init, warmup=70, samples=50, blocks=2, **settings)
    assert wide.compile_s < 1.0  # found compiled, not compiled again
    assert nuts.length_capacity(70) == nuts.length_capacity(25) == nuts.MIN_CAPACITY
    monkeypatch.setattr(nuts, "MIN_CAPACITY", 1)
    assert nuts.length_capacity(70) == 128 and nuts.length_capacity(25) == 32
    tight = build_sampler(_scaled_normal, init, warmup=70, samples=50, blocks=2, **settings)
    assert tight.compile_s > 0.05  # compiled for the smaller capacities
    runs = [run_sampler(s, jax.random.key(4), init) for s in (wide, tight)]
    assert runs[0].position.shape == (2, 50, 3)
    for field in ("position", "logdensity", "step_size", "inverse_mass_matrix", "warmup_steps"):
        np.testing.assert_array_equal(getattr(runs[0], field), getattr(runs[1], field))
    assert runs[0].position.std(axis=1).min() > 0.1  # the chains moved


def test_map_recovers_theta(recovery_data):
    theta = fit_map(recovery_data, steps=400)
    np.testing.assert_allclose(theta["r"], TRUE["r"], atol=0.05)
    np.testing.assert_allclose(theta["gamma"], TRUE["gamma"], atol=0.05)
    np.testing.assert_allclose(theta["r"].sum(), 1.0, rtol=1e-5)


def test_log_posterior_does_not_retrace(recovery_data):
    f = log_posterior_fn(design_tensor(recovery_data))

    @jax.jit
    @chex.assert_max_traces(n=1)
    def value_and_grad(position):
        return jax.value_and_grad(f)(position)

    for x in (-0.5, 0.0, 0.5):
        value, _ = value_and_grad({"r_logits": jnp.full(1, x), "gamma_logit": jnp.full(2, x)})
        assert np.isfinite(float(value))


def test_log_posterior_with_sampled_eta_and_a_third_module():
    modules = (*default_modules(), Module("rover_following", ("rover",), 1.0, "spatial"))
    theta = {"r": jnp.array([0.3, 0.5, 0.2]), "gamma": jnp.array([0.6, 0.8, 0.7]), "eta": 0.1}
    data = synthetic_dataset(jax.random.key(5), theta, modules, SyntheticConfig(10, 10))
    f = log_posterior_fn(design_tensor(data, modules))
    position = to_unconstrained(theta, sample_eta=True)
    value, grad = jax.jit(jax.value_and_grad(f))(position)
    assert np.isfinite(float(value))
    chex.assert_shape([grad["r_logits"], grad["gamma_logit"], grad["log_eta"]], [(2,), (3,), ()])
    # Prior and Jacobian of log eta enter: moving eta changes the density beyond the likelihood.
    assert float(grad["log_eta"]) != 0.0


def test_fit_to_json_with_sampled_eta(fit, recovery_data):
    samples = {**fit.samples, "eta": np.full(fit.samples["r"].shape[:2], 0.12)}
    result = fit._replace(samples=samples, summary=summarize(samples))
    record = fit_to_json(result, default_modules(), data_info(recovery_data))
    assert set(record["posterior"]) == {"r", "gamma", "eta"}
    assert record["posterior"]["eta"]["mean"] == pytest.approx(0.12)
    json.dumps(record)


# ---- serialisation and plots -------------------------------------------------------------------


def test_fit_to_json_and_back(fit, recovery_data, tmp_path):
    record = fit_to_json(fit, default_modules(), data_info(recovery_data))
    assert set(record) == {"modules", "params", "posterior", "diagnostics", "timing_s", "data"}
    assert set(record["params"]) == {"r", "gamma", "eta"}
    assert set(record["posterior"]["r"]) == {"mean", "q05", "q95", "rhat", "ess_bulk"}
    assert set(record["diagnostics"]) == set(DIAGNOSTICS)
    assert record["diagnostics"]["coordinates"] == "contrast"
    assert set(record["timing_s"]) == set(TIMING)
    assert record["data"]["episodes"] == 40
    assert record["data"]["timesteps"] == int(np.asarray(recovery_data.valid).sum())
    path = tmp_path / "fit.json"
    path.write_text(json.dumps(record))
    params, modules = theta_from_json(json.loads(path.read_text()))
    assert modules == default_modules()
    np.testing.assert_allclose(params["r"], fit.theta["r"], rtol=1e-6)


def test_params_only_file_defaults_the_modules():
    params, modules = theta_from_json(
        {"params": {"r": [0.4, 0.6], "gamma": [0.5, 0.9], "eta": 0.1}}
    )
    assert modules == default_modules()
    np.testing.assert_allclose(params["gamma"], [0.5, 0.9])


@pytest.mark.parametrize(
    ("record", "match"),
    [
        ({}, "params"),
        ({"params": {"r": [0.5, 0.6], "gamma": [0.5, 0.5], "eta": 0.1}}, "simplex"),
        ({"params": {"r": [1.0], "gamma": [0.5], "eta": 0.1}}, "shape"),
        ({"params": {"r": [0.5, 0.5], "gamma": [0.5, 0.5]}}, "missing"),
    ],
)
def test_params_from_json_rejects_bad_files(record, match):
    with pytest.raises(ValueError, match=match):
        theta_from_json(record)


def test_plot_traces_writes_a_png(fit, tmp_path):
    path = tmp_path / "traces.png"
    plot_traces(fit, str(path))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- FIT.nc: an ArviZ InferenceData -----------------------------------------------------------


def test_fit_nc_opens_in_arviz_with_its_structure_and_diagnostics(fit, recovery_data, tmp_path):
    """``write_fit`` writes ``FIT.nc`` beside ``FIT.json``: ArviZ opens it, with named dims, the
    constrained and unconstrained draws and NUTS's statistics; ArviZ's R-hat and bulk ESS of
    its draws are the record's."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # arviz announces its refactor on import
        import arviz as az

    path = tmp_path / "fit.json"
    record = fit_to_json(fit, default_modules(), data_info(recovery_data))
    assert write_fit(str(path), fit, record) == str(tmp_path / "fit_draws.npz")
    draws = str(tmp_path / "fit.nc")
    written = json.loads(path.read_text())
    assert (written["draws_file"], written["netcdf_file"]) == ("fit_draws.npz", "fit.nc")
    idata = az.from_netcdf(draws)
    assert set(idata.groups()) >= {"posterior", "sample_stats"}
    post, stats = idata.posterior, idata.sample_stats
    assert dict(post.sizes) == {"chain": 2, "draw": 200, "module": 2}
    assert list(post["module"].values) == [m.name for m in default_modules()]
    assert post["r"].dims == post["gamma"].dims == ("chain", "draw", "module")
    assert post["eta"].dims == ("chain", "draw")
    assert post["log_contrast"].dims == post["gamma_logit"].dims == ("chain", "draw", "module")
    np.testing.assert_allclose(post["gamma"].values, fit.samples["gamma"])
    np.testing.assert_allclose(post["gamma_logit"].values, fit.trace.position["gamma_logit"])
    for name in ("diverging", "tree_depth", "energy", "acceptance_rate", "step_size"):
        assert stats[name].dims == ("chain", "draw"), name
    assert stats["diverging"].dtype == bool and int(stats["diverging"].sum()) == 0
    np.testing.assert_allclose(stats["step_size"].values[:, 0], fit.trace.step_size)
    rhat = az.rhat(idata, var_names=["r", "gamma", "eta"])
    ess = az.ess(idata, var_names=["r", "gamma", "eta"], method="bulk")
    for name in ("r", "gamma", "eta"):
        ours = record["posterior"][name]
        np.testing.assert_allclose(rhat[name].values, ours["rhat"], rtol=1e-6)
        np.testing.assert_allclose(ess[name].values, ours["ess_bulk"], rtol=1e-3)
    assert record["diagnostics"]["rhat_max"] == pytest.approx(
        max(float(rhat[n].max()) for n in ("r", "gamma", "eta"))
    )


def test_load_draws_reads_fit_nc(fit, recovery_data, tmp_path):
    from excavator_jax.irl.inference import load_draws

    path = str(tmp_path / "fit.json")
    record = dict(fit_to_json(fit, default_modules(), data_info(recovery_data)))
    write_fit(path, fit, record)
    draws = load_draws(path, json.loads(open(path).read()), 2)
    np.testing.assert_allclose(draws["r"], fit.samples["r"])
    np.testing.assert_allclose(draws["eta"], fit.samples["eta"])


@pytest.mark.parametrize("rho", [-0.3, 0.0, 0.5, 0.9, 0.99])
@pytest.mark.parametrize("draws", [10, 100, 1000])
def test_ess_bulk_and_rhat_are_arviz_on_autocorrelated_chains(rho, draws):
    """The record's bulk ESS and R-hat are ArviZ's estimators (Stan's), negative and strong
    autocorrelation and short chains included, where a truncation detail shows."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az

    rng = np.random.default_rng(int(1000 * (rho + 1)) + draws)
    noise = rng.normal(size=(4, draws))
    x = np.zeros_like(noise)
    x[:, 0] = noise[:, 0]
    for i in range(1, draws):
        x[:, i] = rho * x[:, i - 1] + noise[:, i]
    np.testing.assert_allclose(ess_bulk(x), az.ess(x, method="bulk"), rtol=1e-9)
    np.testing.assert_allclose(rhat(x), az.rhat(x, method="rank"), rtol=1e-9)
