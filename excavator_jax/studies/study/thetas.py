"""θ of the study's IRL agents of the expert source: one compiled program for all of them.

Each agent of :data:`IRL_AGENTS` is the IRL agent of :data:`EXPERT_FULL_SET` with some θ: the
paper's agents (the fit, its posterior draws, the prior's θ, each module alone) with weight 0
on ``path_placement``, the path agent with weight 0 on ``targeted_placement``
(``modular.embed_theta``: the same ``Q``).
"""

from __future__ import annotations

import numpy as np

from excavator_jax.agents import modular
from excavator_jax.irl import inference
from excavator_jax.irl.modules import modules_by_name
from excavator_jax.runs.artefacts import Fit
from excavator_jax.studies.study.record import AGENTS, PAPER_MODULES

__all__ = ["EXPERT_FULL_SET", "IRL_AGENTS", "study_thetas"]

#: The agents that are the IRL agent with some θ: one compiled program for all of them, of
#: :data:`EXPERT_FULL_SET` (the paper's agents with weight 0 on ``path_placement``,
#: ``irl_path`` with weight 0 on ``targeted_placement``: ``modular.embed_theta``).
IRL_AGENTS = AGENTS[:6]

#: The modules of the expert source's IRL program: the paper's two and ``path_placement``.
EXPERT_FULL_SET: tuple[str, ...] = (*PAPER_MODULES, "path_placement")


def study_thetas(fit: Fit, posterior: Fit, path_fit: Fit) -> dict[str, dict]:
    """θ of each IRL agent of one seed, from its fit, ``posterior`` (the same fit read as
    evenly thinned draws) and ``path_fit`` (``PATH_MODULES`` fitted to the same
    demonstrations), each of :data:`EXPERT_FULL_SET` (``modular.embed_theta``).

    Returns:
      ``{agent: θ}`` for :data:`IRL_AGENTS`; ``irl_posterior``'s θ is the batch of draws, the
      others single θ.
    """
    full = modules_by_name(EXPERT_FULL_SET)
    paper = _paper_thetas(fit, posterior)
    thetas = {a: modular.embed_theta(t, fit.modules, full) for a, t in paper.items()}
    thetas["irl_path"] = modular.embed_theta(path_fit.theta, path_fit.modules, full)
    return thetas


def _paper_thetas(fit: Fit, posterior: Fit) -> dict[str, dict]:
    """θ of the paper's modules of each IRL agent but ``irl_path``."""
    theta = {k: np.asarray(v, np.float64) for k, v in fit.theta.items()}
    prior = inference.Prior()
    n = len(fit.modules)
    return {
        "irl": theta,
        "irl_posterior": posterior.theta,
        "irl_prior": dict(
            theta,
            r=np.full(n, 1.0 / n),
            gamma=np.full(n, prior.gamma_a / (prior.gamma_a + prior.gamma_b)),
        ),
        "irl_target_only": modular.single_module_theta(theta, fit.modules, "targeted_placement"),
        "irl_obstacle_only": modular.single_module_theta(theta, fit.modules, "obstacle_avoidance"),
    }
