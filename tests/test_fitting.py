"""``runs.fitting``: from a demonstration set to a fit, and what its record adds."""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

from excavator_jax.irl.features import LookaheadConfig, features_of_demos, lookahead_to_dict
from excavator_jax.irl.likelihood import make_log_likelihood
from excavator_jax.irl.modules import default_modules
from excavator_jax.irl.path import PathConfig
from excavator_jax.runs import fitting


class _PathFeatures(NamedTuple):
    valid: np.ndarray
    allowed: np.ndarray
    path: np.ndarray
    actions: np.ndarray


def test_the_path_summary_counts_the_reads_off_the_field():
    config = PathConfig()
    far = config.unreachable
    features = _PathFeatures(
        valid=np.array([[True, True, False]]),
        allowed=np.array([[[True, True, False], [True, False, True], [True, True, True]]]),
        path=np.array([[[1.0, far, far], [far, 2.0, 3.0], [far, far, far]]]),
        actions=np.array([[1, 2, 0]]),
    )
    # Allowed at the valid timesteps: actions 0 and 1, then 0 and 2; off the field among them:
    # action 1 at the first, action 0 at the second; taken off the field: the first timestep's.
    # The third timestep is not valid, so nothing of it counts.
    summary = fitting.path_summary(features, config)
    assert summary == {"reads": 4, "off_field": 2, "off_field_taken": 1}


def test_a_fit_of_demonstrations_records_its_features_lookahead_and_machine(env, still_demos):
    lookahead = LookaheadConfig()
    dataset = features_of_demos(still_demos, env, lookahead)
    # The sizes of the quick study's fits: the same compiled sampler.
    small = dict(chains=2, warmup=100, samples=100, seed=2, progress=False)
    result, record = fitting.fit_demos(still_demos, env=env, dataset=dataset, **small)
    assert record["dynamics"] == "servo"
    assert record["data"]["lookahead"] == lookahead_to_dict(lookahead)
    assert "path" not in record["data"]  # no module reads the path distance
    timing = record["timing_s"]
    assert timing["total"] >= timing["sampling"] and timing["features"] >= 0
    assert np.shape(result.samples["r"])[:2] == (2, 100)
    # The likelihood of a demonstration set is that of its features (to float32's rounding: the
    # two are separate programs).
    theta = {"r": jnp.array([0.4, 0.6]), "gamma": jnp.array([0.8, 0.7]), "eta": jnp.asarray(0.05)}
    direct = float(make_log_likelihood(dataset, default_modules())(theta))
    of_demos = float(fitting.log_likelihood_of_demos(still_demos, env=env)(theta))
    assert of_demos == pytest.approx(direct, rel=1e-6) and of_demos != 0.0
