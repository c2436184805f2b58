"""Who plays in a study, and their evaluations on the held-out set.

:func:`shared_program` makes every agent of the study a member of one compiled pool program
(``policy.SharedProgram``), so the environment compiles once for all of them;
:func:`evaluate_stage` plays every agent of every seed on the held-out set, episode ``i`` with
key ``i`` of the study's ``eval_seed`` whoever plays it: the IRL agents of the expert source
(one program, θ as data), on the hydraulic machine ``irl_dynamic`` (its lookahead through the
machine's dynamics), each seed's BC networks, the human source's agents and the expert.

``study`` below is ``protocol``'s record of one study (its folder, config, masks, stages,
environment and seeds).
"""

from __future__ import annotations

import os

import numpy as np

from excavator_jax.agents import bc, expert, human, modular
from excavator_jax.agents.policy import DECODINGS, SharedProgram
from excavator_jax.core.keys import episode_keys
from excavator_jax.core.stages import timed
from excavator_jax.irl.features import LookaheadConfig
from excavator_jax.irl.modules import modules_by_name
from excavator_jax.runs import artefacts
from excavator_jax.sim.env import Env
from excavator_jax.studies.study.human_source import evaluate_human
from excavator_jax.studies.study.record import DYNAMIC_AGENT, HUMAN_FULL_SET
from excavator_jax.studies.study.runs import Runs, evaluate_runs
from excavator_jax.studies.study.thetas import EXPERT_FULL_SET, study_thetas

__all__ = ["DYNAMIC_LOOKAHEAD", "evaluate_stage", "shared_program"]

#: ``DYNAMIC_AGENT``'s lookahead (a study on the hydraulic machine): the default one, rolled
#: through the machine's dynamics.
DYNAMIC_LOOKAHEAD = LookaheadConfig(rollout="dynamic")


def shared_program(env: Env, config) -> SharedProgram:
    """Every agent of the study as a member of one compiled pool program: the IRL agents
    (``EXPERT_FULL_SET``; with ``human``, ``HUMAN_FULL_SET`` too; a template θ of equal weights
    stands for their shapes), BC networks of each shape the grid may choose (the observation's
    and the features'; untrained templates: the program exists before the demonstrations), the
    expert and, with ``human``, the operator; on the hydraulic machine ``DYNAMIC_AGENT``'s
    program too. The environment compiles once for all of them."""
    sets = [modules_by_name(EXPERT_FULL_SET)]
    if config.human:
        sets.append(modules_by_name(HUMAN_FULL_SET))
    templates = [modular.irl_template(env, m) for m in sets]
    if env.hydraulic:  # the expert source's modules, through the dynamics
        templates.append(modular.irl_template(env, sets[0], lookahead_config=DYNAMIC_LOOKAHEAD))
    for width, depth in bc.grid_shapes(config.bc_grid):
        templates.append(bc.bc_template(width, depth, placeholder=True))
        templates.append(
            bc.bc_template(width, depth, inputs="lookahead", env=env, placeholder=True)
        )
    templates.append(expert.expert_policy(env))
    if config.human:
        templates.append(human.human_policy(env))
    return SharedProgram(templates)


def _evaluate_irl(study, pipelines, heldout, keys, join) -> dict[tuple, dict]:
    """Every IRL agent of every seed (the sweep's too), both decodings, every mask: one
    program, one call."""
    config = study.config
    everyone = np.arange(config.episodes)
    eff_masks = (config.efficiency_mask,)
    lookahead = artefacts.fit_from_record(pipelines[0]["fit"]).lookahead  # the study's fits'
    full = modules_by_name(EXPERT_FULL_SET)
    plan = Runs()
    for d in DECODINGS:
        for k, p in enumerate(pipelines):
            fit = artefacts.fit_from_record(p["fit"])
            path_fit = artefacts.fit_from_record(p["path_fit"])
            for agent, theta in study_thetas(fit, p["posterior"], path_fit).items():
                plan.add((agent, d, k), everyone, study.masks, theta, d == "greedy")
            for n, (fit_name, _) in p["efficiency"].items():
                swept = artefacts.load_fit(os.path.join(p["folder"], fit_name))
                theta = modular.embed_theta(swept.theta, swept.modules, full)
                plan.add((f"irl@{n}", d, k), everyone, eff_masks, theta, d == "greedy")
    return _evaluate_irl_plan(study, "eval_irl", plan, lookahead, heldout, keys, join)


def _evaluate_irl_plan(study, name, plan, lookahead, heldout, keys, join) -> dict[tuple, dict]:
    """The IRL agents of ``plan`` (θ of ``EXPERT_FULL_SET``) with ``lookahead``: one call into
    ``stages/NAME.npz``."""
    full = modules_by_name(EXPERT_FULL_SET)
    policy = modular.irl_policy(
        study.env, plan.theta(), full, lookahead_config=lookahead, episode_greedy=plan.greedy()
    )
    return evaluate_runs(
        study.stages, name, join(policy), heldout, plan, keys, study.config, study.env
    )


def _evaluate_dynamic(study, pipelines, heldout, keys, join) -> dict[tuple, dict]:
    """``DYNAMIC_AGENT`` of every seed (its fit through the machine's dynamics, acting with
    the same lookahead), both decodings, every mask: one call."""
    everyone = np.arange(study.config.episodes)
    full = modules_by_name(EXPERT_FULL_SET)
    plan = Runs()
    for d in DECODINGS:
        for k, p in enumerate(pipelines):
            fit = artefacts.fit_from_record(p["dynamic_fit"])
            theta = modular.embed_theta(fit.theta, fit.modules, full)
            plan.add((DYNAMIC_AGENT, d, k), everyone, study.masks, theta, d == "greedy")
    name, lookahead = "eval_irl_dynamic", DYNAMIC_LOOKAHEAD
    return _evaluate_irl_plan(study, name, plan, lookahead, heldout, keys, join)


def _evaluate_bc(study, pipelines, heldout, keys, join) -> dict[tuple, dict]:
    """Each seed's BC networks (``bc``, ``bc_features``, the sweep's), both decodings: one call
    each (their weights are data: one program per network shape)."""
    config, env = study.config, study.env
    everyone = np.arange(config.episodes)
    eff_masks = (config.efficiency_mask,)
    outcomes = {}
    for k, p in enumerate(pipelines):
        networks = {"bc": ("bc", study.masks), "bc_features": ("bc_features", study.masks)}
        networks.update(
            {f"bc@{n}": (folder, eff_masks) for n, (_, folder) in p["efficiency"].items()}
        )
        for agent, (folder, agent_masks) in networks.items():
            plan = Runs()
            for d in DECODINGS:
                plan.add((agent, d, k), everyone, agent_masks, greedy=d == "greedy")
            policy = join(
                artefacts.bc_agent(
                    os.path.join(p["folder"], folder), env, episode_greedy=plan.greedy()
                )
            )
            name = f"eval_{agent.replace('@', '_')}_seed{k}"
            outcomes.update(
                evaluate_runs(study.stages, name, policy, heldout, plan, keys, config, env)
            )
    return outcomes


def _evaluate_expert(study, heldout, keys, join) -> dict[tuple, dict]:
    """The expert, once (under seed 0), on the first ``expert_episodes``, both decodings."""
    config, env = study.config, study.env
    plan = Runs()
    for d in DECODINGS:
        plan.add(
            ("expert", d, 0), np.arange(config.expert_episodes), study.masks, greedy=d == "greedy"
        )
    flags = plan.greedy()
    policy = join(
        expert.expert_policy(env, [expert.ExpertStyle()] * flags.size, episode_greedy=flags)
    )
    return evaluate_runs(study.stages, "eval_expert", policy, heldout, plan, keys, config, env)


def evaluate_stage(study, pipelines, heldout, join) -> dict[tuple, dict]:
    """Every agent on the held-out set, episode ``i`` with key ``i`` of ``eval_seed`` whoever
    plays it; ``{(agent, decoding, seed k, mask): outcomes}``."""
    config = study.config
    keys = episode_keys(study.eval_seed, config.episodes)
    outcomes: dict[tuple, dict] = {}
    with timed(study.stages, "evaluate", study.bar):
        outcomes.update(_evaluate_irl(study, pipelines, heldout, keys, join))
        if study.env.hydraulic:
            outcomes.update(_evaluate_dynamic(study, pipelines, heldout, keys, join))
        outcomes.update(_evaluate_bc(study, pipelines, heldout, keys, join))
        if config.human:
            outcomes.update(
                evaluate_human(
                    study.stages,
                    pipelines,
                    heldout,
                    keys,
                    config,
                    config.human_masks,
                    study.env,
                    join,
                )
            )
        outcomes.update(_evaluate_expert(study, heldout, keys, join))
    return outcomes
