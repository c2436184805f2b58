"""excavator_jax: JAX-native simulation and modular inverse reinforcement learning for a lunar
excavator swing task (after Kim & Ham).

The data flow, one module a step: ``scenarios`` (LHS layouts) → ``env`` (the MJX scene, pure
``reset``/``step``) → ``features`` (lookahead psychological distances) → ``likelihood`` (modular
IRL) → ``inference`` (BlackJAX NUTS) → ``policies`` → ``evaluation``.
"""

from excavator_jax.cache import enable_compilation_cache
from excavator_jax.demos import Demos, collect_demos, load_demos, save_demos
from excavator_jax.env import ACTIONS, NOOP, OBS_FIELDS, OBS_SIZE, Env, EnvConfig, State, make_env
from excavator_jax.evaluation import evaluate
from excavator_jax.features import LookaheadConfig, features_of_demos, make_scene_log_likelihood
from excavator_jax.inference import fit_map, fit_nuts
from excavator_jax.likelihood import make_log_likelihood
from excavator_jax.modules import Module, default_modules
from excavator_jax.policies import Policy, irl_policy, policy_from_spec, random_policy
from excavator_jax.scenarios import (
    ScenarioConfig,
    Scenarios,
    load_scenarios,
    paper_split,
    sample_scenarios,
    save_scenarios,
    validate_scenarios,
)
from excavator_jax.scene import Scene, arm_points, make_scene

__version__ = "0.1.0"

__all__ = [
    "ACTIONS",
    "NOOP",
    "OBS_FIELDS",
    "OBS_SIZE",
    "Demos",
    "Env",
    "EnvConfig",
    "LookaheadConfig",
    "Module",
    "Policy",
    "ScenarioConfig",
    "Scenarios",
    "Scene",
    "State",
    "arm_points",
    "collect_demos",
    "default_modules",
    "enable_compilation_cache",
    "evaluate",
    "features_of_demos",
    "fit_map",
    "fit_nuts",
    "irl_policy",
    "load_demos",
    "load_scenarios",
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
