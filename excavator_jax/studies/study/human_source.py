"""The human-like operator as the study's second data source (see ``study``'s module doc).

Per seed, :func:`human_pipeline` records the operator's demonstrations of the seed's training
scenarios, fits every module set of ``study_record.HUMAN_MODULE_SETS`` to them (one feature
pass) and trains BC; :func:`evaluate_human` plays the held-out set with every module set's
agent (one compiled program: the full set, ``study_record.HUMAN_FULL_SET``, weight 0 on what a
set lacks), each seed's BC and
the operator itself.
"""

from __future__ import annotations

import os

import numpy as np

from excavator_jax.agents import bc, human, modular
from excavator_jax.agents.policy import DECODINGS
from excavator_jax.core import fileio
from excavator_jax.core.cache import relieve_memory_maps
from excavator_jax.irl import inference
from excavator_jax.irl.features import LookaheadConfig, features_of_demos
from excavator_jax.irl.modules import modules_by_name
from excavator_jax.irl.path import PathConfig
from excavator_jax.runs import artefacts, demos, fitting
from excavator_jax.sim.scenarios import paper_split
from excavator_jax.studies.study.record import HUMAN_FULL_SET, HUMAN_MODULE_SETS
from excavator_jax.studies.study.runs import Runs, evaluate_runs

__all__ = ["evaluate_human", "human_pipeline", "recorded_demos"]


def evaluate_human(stages, pipelines, heldout, keys, config, masks, env, join=None) -> dict:
    """The human source's agents on the held-out set under ``masks``: every module set's IRL
    agent of every seed (one program, the full module set), each seed's ``human_bc``, and the
    operator itself (sampled, on the first ``expert_episodes``). ``join(policy)`` makes them
    members of the study's shared program (``policy.SharedProgram.join``)."""
    join = join or (lambda policy: policy)
    full = modules_by_name(HUMAN_FULL_SET)
    everyone = np.arange(config.episodes)
    outcomes = {}
    plan = Runs()
    for d in DECODINGS:
        for k, p in enumerate(pipelines):
            for agent, fit in p["human"]["fits"].items():
                read = artefacts.fit_from_record(fit)
                embedded = modular.embed_theta(read.theta, read.modules, full)
                plan.add((agent, d, k), everyone, masks, embedded, d == "greedy")
    policy = join(modular.irl_policy(env, plan.theta(), full, episode_greedy=plan.greedy()))
    outcomes.update(
        evaluate_runs(stages, "eval_human_irl", policy, heldout, plan, keys, config, env)
    )
    for k, p in enumerate(pipelines):
        plan = Runs()
        for d in DECODINGS:
            plan.add(("human_bc", d, k), everyone, masks, greedy=d == "greedy")
        folder = os.path.join(p["folder"], p["human"]["bc"])
        policy = join(artefacts.bc_agent(folder, env, episode_greedy=plan.greedy()))
        name = f"eval_human_bc_seed{k}"
        outcomes.update(evaluate_runs(stages, name, policy, heldout, plan, keys, config, env))
    plan = Runs()
    plan.add(("human", "sample", 0), np.arange(config.expert_episodes), masks)
    policy = join(human.human_policy(env))
    outcomes.update(evaluate_runs(stages, "eval_human", policy, heldout, plan, keys, config, env))
    return outcomes


def recorded_demos(file: str, demonstrator, seed: int, config, env, shared, **kwargs):
    """``demonstrator``'s demonstrations of the seed's first ``train_episodes`` training scenarios
    from ``config.styles`` styles, recorded once into ``file``, as a member of the study's
    ``shared`` program (its queue and slots)."""
    if not os.path.exists(file):
        train, _ = paper_split(seed)
        recorded = demos.collect_styled_demos(
            demonstrator,
            env,
            train[: config.train_episodes],
            seed,
            styles=config.styles,
            progress=False,
            chunk_size=config.chunk_size,
            slots=config.slots,
            queue=config.chunk_size,
            join=shared.member,
            **kwargs,
        )
        demos.save_demos(file, recorded)
    return demos.load_demos(file)


def human_pipeline(path, seed: int, config, env, chosen, nuts: dict, shared) -> dict:
    """The human-like operator's demonstrations of the seed's training scenarios, a fit of each
    module set of :data:`HUMAN_MODULE_SETS` (one feature pass for all) and BC with ``chosen``.

    Returns:
      ``{"fits": {agent: fit record}, "bc": folder (relative), "demos": {...}}``.
    """
    os.makedirs(path("human"), exist_ok=True)
    recorded = recorded_demos(path("human/demos.npz"), human.HUMAN, seed, config, env, shared)
    lookahead, dataset, fits = LookaheadConfig(), None, {}
    for agent, names in HUMAN_MODULE_SETS.items():
        name = f"human/fit_{agent.removeprefix('human_')}.json"
        if not os.path.exists(path(name)):
            relieve_memory_maps()  # every module set compiles its own sampler
            if dataset is None:  # the path distances too: some sets read them
                dataset = features_of_demos(recorded, env, lookahead, PathConfig())
            result, record = fitting.fit_demos(
                recorded, modules_by_name(names), env=env, dataset=dataset, **nuts
            )
            inference.write_fit(path(name), result, record)
        fits[agent] = fileio.read_json(path(name), "study fit")
    if not os.path.exists(path("human/bc/config.json")):
        bc.train_bc_from_demos(
            recorded, path("human/bc"), grid="none", seed=seed, progress=False, base=chosen
        )
    success = np.asarray(recorded.success, bool)
    decisions = np.asarray(recorded.valid).sum(1)
    return {
        "fits": fits,
        "bc": "human/bc",
        "demos": {
            "episodes": int(success.size),
            "success_rate": float(success.mean()),
            "median_decisions": float(np.median(decisions[success])) if success.any() else None,
        },
    }
