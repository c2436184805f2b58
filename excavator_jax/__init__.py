"""excavator_jax: JAX-native simulation and modular inverse reinforcement learning for a lunar
excavator swing task (after Kim & Ham).

The folders read as the data flow, each importing only the ones before it:

* ``core``: errors, files, the compilation cache, keys, names, statistics, stages;
* ``sim``: the MJX scene, LHS scenarios and the environment (``reset``/``step``/mask);
* ``irl``: lookahead features, the modular-IRL likelihood and its inference (BlackJAX NUTS);
* ``agents``: the policy interface, the IRL agent (θ as data), the demonstrators, BC;
* ``runs``: episode pools, demonstrations, evaluation, fits, the loaders of the library's files;
* ``studies``: the paper's reproduction, the study of its claims, calibration;
* ``apps``: the command line and teleoperation.

The names most scripts need are importable from here (``excavator_jax.make_env``, ...).
"""

import importlib
import importlib.util

# The public names and the modules they live in. They are imported on first use (PEP 562), so
# ``import excavator_jax`` (and the command line) starts without JAX's backend: the command line
# can still choose the number of CPU devices.
_EXPORTS = {
    "enable_compilation_cache": "core.cache",
    "InputError": "core.errors",
    **dict.fromkeys(
        (
            "ACTIONS",
            "NOOP",
            "NUM_ACTIONS",
            "OBS_FIELDS",
            "OBS_SIZE",
            "Env",
            "EnvConfig",
            "State",
            "hold_action",
            "make_env",
        ),
        "sim.env",
    ),
    **dict.fromkeys(
        (
            "ScenarioConfig",
            "Scenarios",
            "load_scenarios",
            "paper_split",
            "sample_scenarios",
            "save_scenarios",
            "validate_scenarios",
        ),
        "sim.scenarios",
    ),
    **dict.fromkeys(("Scene", "arm_points", "make_scene"), "sim.scene"),
    "FeatureDataset": "irl.dataset",
    **dict.fromkeys(("Module", "available_modules", "default_modules"), "irl.modules"),
    **dict.fromkeys(("LookaheadConfig", "features_of_demos"), "irl.features"),
    "make_scene_log_likelihood": "irl.scene_likelihood",
    "make_log_likelihood": "irl.likelihood",
    **dict.fromkeys(("NUTSConfig", "fit_map", "fit_nuts"), "irl.inference"),
    **dict.fromkeys(("Policy", "random_policy"), "agents.policy"),
    "irl_policy": "agents.modular",
    **dict.fromkeys(("Demos", "collect_demos", "load_demos", "save_demos"), "runs.demos"),
    "evaluate": "runs.evaluation",
    "evaluate_draws": "runs.predictive",
    **dict.fromkeys(("Fit", "load_fit"), "runs.artefacts"),
    "fit_demos": "runs.fitting",
    "policy_from_spec": "runs.registry",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"excavator_jax.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    if not name.startswith("_") and importlib.util.find_spec(f"excavator_jax.{name}") is not None:
        return importlib.import_module(f"excavator_jax.{name}")  # a folder, e.g. ex.sim
    raise AttributeError(f"module 'excavator_jax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))


__version__ = "0.1.0"

__all__ = [
    "ACTIONS",
    "NOOP",
    "NUM_ACTIONS",
    "OBS_FIELDS",
    "OBS_SIZE",
    "Demos",
    "Env",
    "EnvConfig",
    "FeatureDataset",
    "Fit",
    "InputError",
    "LookaheadConfig",
    "Module",
    "NUTSConfig",
    "Policy",
    "ScenarioConfig",
    "Scenarios",
    "Scene",
    "State",
    "arm_points",
    "available_modules",
    "collect_demos",
    "default_modules",
    "enable_compilation_cache",
    "evaluate",
    "evaluate_draws",
    "features_of_demos",
    "fit_demos",
    "fit_map",
    "fit_nuts",
    "irl_policy",
    "load_demos",
    "load_fit",
    "load_scenarios",
    "hold_action",
    "make_env",
    "make_log_likelihood",
    "make_scene",
    "make_scene_log_likelihood",
    "paper_split",
    "policy_from_spec",
    "random_policy",
    "sample_scenarios",
    "save_demos",
    "save_scenarios",
    "validate_scenarios",
]
