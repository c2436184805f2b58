"""A small version of experiments/parameter_recovery.py: θ known, demonstrated in the env, fit back."""

import importlib.util
import os
import sys

import pytest


def _load():
    path = os.path.join(os.path.dirname(__file__), "..", "experiments", "parameter_recovery.py")
    spec = importlib.util.spec_from_file_location("parameter_recovery", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_known_theta_is_recovered_from_environment_demos():
    rec = _load()
    config = rec.RecoveryConfig(
        thetas=1, episodes=10, chains=2, warmup=150, samples=150, interval=0.99
    )
    result = rec.make_recovery(config)()
    row = result["rows"][0]
    assert row["timesteps"] > 300
    assert all(row["covered"].values()), row
    assert result["rhat_max"] < 1.1
    assert result["mean_abs_error"]["r[0]"] < 0.25
