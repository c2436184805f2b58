"""Posterior-predictive evaluation: the IRL agent of ``S`` posterior draws on every scenario.

``evaluate_draws(env, draws, scenarios, seed)`` builds the agent that carries the draws as its
contexts and plays each draw on every scenario in one compiled program
(``evaluation.evaluate_contexts``). From a fit file, the same in two lines acts with the fit's
own modules and lookahead::

    fit = artefacts.load_fit("FIT.json", draws=64)
    summary, results, draw = evaluation.evaluate_contexts(artefacts.irl_agent(fit, env), ...)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from excavator_jax.agents.modular import irl_policy
from excavator_jax.irl.features import LookaheadConfig
from excavator_jax.irl.modules import Module
from excavator_jax.runs.evaluation import EpisodeResults, evaluate_contexts
from excavator_jax.sim.env import Env
from excavator_jax.sim.scenarios import Scenarios

__all__ = ["evaluate_draws"]


def evaluate_draws(
    env: Env,
    draws: dict,
    scenarios: Scenarios,
    seed: int,
    modules: Sequence[Module] | None = None,
    decoding: str = "sample",
    *,
    lookahead_config: LookaheadConfig | None = None,
    **options,
) -> tuple[dict, EpisodeResults, np.ndarray]:
    """Every θ of ``draws`` on every scenario, in one program (``evaluate_contexts``).

    Args:
      env: the environment.
      draws: θ with a leading axis ``S`` on every leaf (``inference.thin_draws``).
      scenarios: ``(n,)`` scenarios.
      seed: seed of the episodes' keys.
      modules: the reward's modules (the paper's two if None).
      decoding: ``"sample"`` or ``"greedy"``.
      lookahead_config: the agent's lookahead (the default one if None; a fit's own is
        ``artefacts.load_fit(path).lookahead``).
      **options: ``chunk_size``, ``slots``, ``progress``, ``checkpoint``, ``stamp``, ``mask``,
        as for ``evaluation.rollout_episodes``.

    Returns:
      ``(summary, results, draw)`` as ``evaluation.evaluate_contexts``.
    """
    policy = irl_policy(env, draws, modules, decoding=decoding, lookahead_config=lookahead_config)
    return evaluate_contexts(policy, scenarios, seed, env=env, **options)
