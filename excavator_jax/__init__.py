"""excavator_jax: JAX-native simulation and modular inverse reinforcement learning for a lunar
excavator swing task (after Kim & Ham).

The data flow, one module a step: ``scenarios`` (LHS layouts) → ``env`` (the MJX scene, pure
``reset``/``step``) → ``features`` (lookahead psychological distances) → ``likelihood`` (modular
IRL) → ``inference`` (BlackJAX NUTS) → ``irl`` (the agent, θ as data) → ``evaluation``.
"""

import importlib
import importlib.util

# The public names and the modules they live in. They are imported on first use (PEP 562), so
# ``import excavator_jax`` (and the command line) starts without JAX's backend: the command line
# can still choose the number of CPU devices.
_EXPORTS = {
    "enable_compilation_cache": "cache",
    **dict.fromkeys(("Demos", "collect_demos", "load_demos", "save_demos"), "demos"),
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
        "env",
    ),
    "InputError": "errors",
    **dict.fromkeys(("evaluate", "evaluate_draws"), "evaluation"),
    "FeatureDataset": "dataset",
    "fit_demos": "pipeline",
    **dict.fromkeys(
        ("LookaheadConfig", "features_of_demos", "make_scene_log_likelihood"), "features"
    ),
    **dict.fromkeys(("fit_map", "fit_nuts"), "inference"),
    "make_log_likelihood": "likelihood",
    **dict.fromkeys(("Module", "available_modules", "default_modules"), "modules"),
    **dict.fromkeys(("Policy", "random_policy"), "policy"),
    "irl_policy": "irl",
    "policy_from_spec": "policies",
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
        "scenarios",
    ),
    **dict.fromkeys(("Scene", "arm_points", "make_scene"), "scene"),
}


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"excavator_jax.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    if not name.startswith("_") and importlib.util.find_spec(f"excavator_jax.{name}") is not None:
        return importlib.import_module(f"excavator_jax.{name}")  # a submodule, e.g. ex.evaluation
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
    "InputError",
    "LookaheadConfig",
    "Module",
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
