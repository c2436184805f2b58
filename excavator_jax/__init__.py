"""excavator_jax: JAX-native simulation and modular inverse reinforcement learning for a lunar
excavator swing task (after Kim & Ham).

The data flow, one module a step: ``scenarios`` (LHS layouts) → ``env`` (the MJX scene, pure
``reset``/``step``) → ``features`` (lookahead psychological distances) → ``likelihood`` (modular
IRL) → ``inference`` (BlackJAX NUTS) → ``policies`` → ``evaluate``.
"""

from excavator_jax.cache import enable_compilation_cache
from excavator_jax.env import ACTIONS, NOOP, OBS_FIELDS, OBS_SIZE, Env, EnvConfig, State, make_env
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
    "Env",
    "EnvConfig",
    "ScenarioConfig",
    "Scenarios",
    "Scene",
    "State",
    "arm_points",
    "enable_compilation_cache",
    "load_scenarios",
    "make_env",
    "make_scene",
    "paper_split",
    "sample_scenarios",
    "save_scenarios",
    "validate_scenarios",
]
