"""One reader per file kind: a fit file read into θ (mean or draws), modules and lookahead."""

import json

import numpy as np
import pytest

from excavator_jax.core.errors import InputError
from excavator_jax.irl.features import LookaheadConfig
from excavator_jax.irl.modules import default_modules, module_to_dict, modules_by_name
from excavator_jax.runs import artefacts

THETA = {"r": [0.3, 0.7], "gamma": [0.6, 0.9], "eta": 0.05}


def _write(path, record) -> str:
    path.write_text(json.dumps(record))
    return str(path)


def test_a_params_only_file_reads_with_the_paper_s_modules_and_the_default_lookahead(tmp_path):
    fit = artefacts.load_fit(_write(tmp_path / "theta.json", {"params": THETA}))
    assert fit.modules == default_modules() and fit.lookahead == LookaheadConfig()
    np.testing.assert_allclose(fit.theta["r"], THETA["r"])
    assert float(fit.theta["eta"]) == pytest.approx(0.05)


def test_a_fit_s_lookahead_and_modules_are_the_agent_s(tmp_path, env):
    names = "obstacle_avoidance,targeted_placement,progress"
    record = {
        "params": {"r": [0.2, 0.5, 0.3], "gamma": [0.5, 0.8, 0.9], "eta": 0.1},
        "modules": [module_to_dict(m) for m in modules_by_name(names)],
        "data": {"lookahead": {"horizon": 8, "spatial_step": 2, "arrival_cap": 150.0}},
    }
    fit = artefacts.load_fit(_write(tmp_path / "fit.json", record))
    assert fit.lookahead.spatial_step == 2 and fit.modules == modules_by_name(names)
    agent = artefacts.irl_agent(fit, env, decoding="greedy")
    assert agent.act_fn.lookahead == fit.lookahead and agent.act_fn.modules == fit.modules
    assert agent.decoding == "greedy"


def test_draws_are_thinned_from_the_file_beside_the_fit(tmp_path):
    rng = np.random.default_rng(0)
    r = rng.dirichlet([1.0, 1.0], size=(2, 10))
    gamma, eta = rng.uniform(0.2, 0.8, (2, 10, 2)), rng.uniform(0.01, 0.2, (2, 10))
    np.savez(tmp_path / "fit_draws.npz", r=r, gamma=gamma, eta=eta)
    path = _write(tmp_path / "fit.json", {"params": THETA, "draws_file": "fit_draws.npz"})
    fit = artefacts.load_fit(path, draws=4)
    assert fit.theta["r"].shape == (4, 2) and fit.theta["eta"].shape == (4,)
    np.testing.assert_array_equal(fit.theta["eta"], eta.reshape(-1)[[0, 6, 13, 19]])
    with pytest.raises(InputError, match="give its path"):
        artefacts.fit_from_record(fit.record, draws=4)
    with pytest.raises(InputError, match=r"1\.\.20"):
        artefacts.load_fit(path, draws=21)


def test_a_bad_fit_file_is_one_clear_error_naming_it(tmp_path):
    path = _write(tmp_path / "bad.json", {"params": {"r": [2.0, -1.0], "gamma": [0.5, 0.5]}})
    with pytest.raises(InputError, match=r"fit '.*bad\.json': invalid fit file"):
        artefacts.load_fit(path)
    with pytest.raises(InputError, match="no such file"):
        artefacts.load_fit(str(tmp_path / "absent.json"))
    with pytest.raises(InputError, match="no such checkpoint folder"):
        artefacts.bc_agent(str(tmp_path / "absent"), None)
