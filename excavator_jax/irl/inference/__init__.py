"""Bayesian inference of the modular reward's parameters: BlackJAX NUTS, and a MAP fit.

* ``posterior``: the unconstrained coordinates (contrast and logit), the prior and the log
  posterior;
* ``diagnostics``: rank-normalised split R-hat and bulk ESS;
* ``warmup``: per-chain warm-ups (mode search and Laplace metric, or Stan's windows);
* ``settings``: ``NUTSConfig``, the sampler's settings, and the choices they take;
* ``nuts``: compiled samplers over chains (``build_sampler``, ``run_sampler``, ``run_nuts``);
* ``fit``: ``fit_nuts`` (the posterior of a feature dataset) and ``fit_map``;
* ``netcdf``: a fit as an ArviZ ``InferenceData`` file (``FIT.nc``);
* ``records``: the fit JSON, its draws, and trace plots.

Inference takes features (``features.features_of_demos``), never demonstrations;
``excavator_jax.runs.fitting.fit_demos`` chains the two. Every public name is importable from
``excavator_jax.irl.inference`` as before the split.
"""

from excavator_jax.irl.inference.diagnostics import ess_bulk, rhat, summarize
from excavator_jax.irl.inference.fit import (
    FIT_NUTS,
    FitResult,
    fit_map,
    fit_nuts,
    fit_result,
    initial_positions,
    prior_starts,
)
from excavator_jax.irl.inference.nuts import (
    NUTSTrace,
    Sampler,
    build_sampler,
    run_nuts,
    run_sampler,
)
from excavator_jax.irl.inference.posterior import (
    CONTRAST_DISTANCE,
    COORDINATES,
    DEFAULT_ETA,
    Prior,
    coordinates_of,
    log_jacobian,
    log_posterior_fn,
    log_prior_fn,
    sample_prior,
    to_constrained,
    to_unconstrained,
)
from excavator_jax.irl.inference.records import (
    data_info,
    draws_path,
    fit_draws,
    fit_to_json,
    load_draws,
    netcdf_path,
    plot_traces,
    theta_from_json,
    thin_draws,
    write_fit,
)
from excavator_jax.irl.inference.settings import (
    ADAPTATIONS,
    CHAIN_METHODS,
    INTEGRATORS,
    NUTSConfig,
)

__all__ = [
    "ADAPTATIONS",
    "CHAIN_METHODS",
    "CONTRAST_DISTANCE",
    "COORDINATES",
    "DEFAULT_ETA",
    "FitResult",
    "INTEGRATORS",
    "NUTSConfig",
    "NUTSTrace",
    "Prior",
    "Sampler",
    "build_sampler",
    "coordinates_of",
    "data_info",
    "draws_path",
    "netcdf_path",
    "fit_draws",
    "ess_bulk",
    "fit_map",
    "FIT_NUTS",
    "fit_nuts",
    "fit_result",
    "fit_to_json",
    "initial_positions",
    "load_draws",
    "log_jacobian",
    "log_posterior_fn",
    "log_prior_fn",
    "theta_from_json",
    "plot_traces",
    "prior_starts",
    "rhat",
    "run_nuts",
    "run_sampler",
    "sample_prior",
    "summarize",
    "thin_draws",
    "to_constrained",
    "to_unconstrained",
    "write_fit",
]
