"""The numbers of a study: per-agent success over seeds, paired tests, data efficiency.

``study.run_study`` plays the episodes; this module turns their outcomes into the ``study.json``
record: for every agent, decoding and mask the success rate over seeds (mean, SD, per seed) and
the collision, timeout and path-length figures; for every pair of agents on the same episodes
McNemar's exact test (per seed and pooled) and the paired path lengths on the episodes both
solve; and the data-efficiency sweep.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from excavator_jax.agents.policy import DECODINGS
from excavator_jax.core import fileio
from excavator_jax.core.stats import (
    bootstrap_mean_ci,
    mcnemar_exact,
    mean_sd,
    seed_episode_difference,
)

__all__ = [
    "ADDED_MODULES",
    "AGENTS",
    "DYNAMIC_AGENT",
    "BAR",
    "bar_target",
    "HUMAN_AGENTS",
    "HUMAN_FULL_SET",
    "HUMAN_MODULE_SETS",
    "PATH_BAR",
    "PATH_MODULES",
    "INFERENCE",
    "PAPER_MODULES",
    "human_source_record",
    "study_agents",
    "study_record",
]

#: The agents of the study, in report order.
AGENTS: tuple[str, ...] = (
    "irl",
    "irl_posterior",
    "irl_prior",
    "irl_target_only",
    "irl_obstacle_only",
    "irl_path",
    "bc",
    "bc_features",
    "expert",
)

#: The agent a study on the hydraulic machine adds (``study_agents``): the paper's modules
#: fitted, and acting, with the lookahead through the machine's dynamics
#: (``LookaheadConfig(rollout="dynamic")``), beside ``irl``'s kinematic lookahead.
DYNAMIC_AGENT = "irl_dynamic"


def study_agents(dynamics: str = "servo") -> tuple[str, ...]:
    """The expert source's agents of a study on ``dynamics``, in report order: :data:`AGENTS`,
    and on the hydraulic machine :data:`DYNAMIC_AGENT` after the IRL agents."""
    if dynamics != "hydraulic":
        return AGENTS
    after = AGENTS.index("bc")  # the IRL agents come first
    return (*AGENTS[:after], DYNAMIC_AGENT, *AGENTS[after:])


#: The paper's two modules, and the modules the library adds (``modules.available_modules``).
PAPER_MODULES: tuple[str, ...] = ("obstacle_avoidance", "targeted_placement")
ADDED_MODULES: tuple[str, ...] = ("joint_limits", "body", "progress")

#: The path agent's modules (``irl_path``, ``human_irl_path``): the dump area approached along
#: the free path (``irl.path``) in place of the paper's straight-line target module.
PATH_MODULES: tuple[str, ...] = ("obstacle_avoidance", "path_placement")

#: The IRL agents fitted to the human-like operator: the paper's modules, the added ones, the
#: added set without each added module (its ablation), the path agent, and the added set with
#: ``path_placement`` too (the path module's contribution to it).
HUMAN_MODULE_SETS: dict[str, tuple[str, ...]] = {
    "human_irl": PAPER_MODULES,
    "human_irl_added": PAPER_MODULES + ADDED_MODULES,
    **{
        f"human_irl_added-{m}": PAPER_MODULES + tuple(a for a in ADDED_MODULES if a != m)
        for m in ADDED_MODULES
    },
    "human_irl_path": PATH_MODULES,
    "human_irl_added+path_placement": PAPER_MODULES + ADDED_MODULES + ("path_placement",),
}

#: Every module of :data:`HUMAN_MODULE_SETS`, in the order their agents' program holds them:
#: each set is this one with weight 0 on what it lacks (``modular.embed_theta``).
HUMAN_FULL_SET: tuple[str, ...] = HUMAN_MODULE_SETS["human_irl_added+path_placement"]

#: The human source's agents, in report order: its IRL agents, BC, and the operator itself.
HUMAN_AGENTS: tuple[str, ...] = (*HUMAN_MODULE_SETS, "human_bc", "human")

#: How the paired differences are tested (``study.json``'s ``protocol.inference``): the seeds'
#: and the episodes' variance components, a t test on seeds - 1 degrees of freedom, and Holm's
#: adjustment over the verdicts' tests. Nothing is resampled.
INFERENCE = {
    "method": "seed and episode variance components, t test on seeds - 1 degrees of freedom",
    "resampling": "none",
    "resamples": 0,
    "multiplicity": "holm",
    "alpha": 0.05,
}

#: The demonstrators: they do not learn, so they play once (seed 0), the first episodes only.
_DEMONSTRATORS = ("expert", "human")

#: The target for the added modules: the IRL agent fitted to the human-like operator's
#: demonstrations with them, greedy, under ``no_obstacles``.
BAR = {
    "agent": "human_irl_added",
    "decoding": "greedy",
    "mask": "no_obstacles",
    "success_at_least": 0.95,
    "collisions_at_most": 0.01,
}


#: The target for the path agent (issue: an agent that finishes on its own): fitted to the
#: human-like operator with ``obstacle_avoidance`` and ``path_placement``, greedy, under
#: ``no_obstacles``.
PATH_BAR = {
    "agent": "human_irl_path",
    "decoding": "greedy",
    "mask": "no_obstacles",
    "success_at_least": 0.97,
    "collisions_at_most": 0.01,
}


def bar_target(bar: dict = BAR) -> str:
    """The target of ``bar`` in words, from its own fields."""
    modules = ", ".join(HUMAN_MODULE_SETS[bar["agent"]])
    return (
        f"{bar['agent']}, the human-like operator's fit with {modules}, "
        f"{bar['decoding']} under {bar['mask']}: success at least {bar['success_at_least']:.0%}, "
        f"collisions at most {bar['collisions_at_most']:.0%}"
    )


def _runs(outcomes: dict, seeds: int, agent: str, decoding: str, mask: str) -> list[dict]:
    """The outcomes of ``agent`` per seed (the demonstrators' one run)."""
    ks = [0] if agent in _DEMONSTRATORS else range(seeds)
    return [outcomes[(agent, decoding, k, mask)] for k in ks]


def _pair_runs(outcomes, config, agent, other, decoding, mask) -> list[dict]:
    """The runs of ``agent`` paired with ``other``'s, one per seed: a demonstrator's one run
    stands beside every seed's, on the episodes the demonstrator played."""
    cut = lambda r: {f: v[: config.expert_episodes] for f, v in r.items()}
    if agent in _DEMONSTRATORS:
        return [cut(outcomes[(agent, decoding, 0, mask)])] * config.seeds
    own = _runs(outcomes, config.seeds, agent, decoding, mask)
    return [cut(r) for r in own] if other in _DEMONSTRATORS else own


def _outcome_stats(runs: list[dict]) -> dict:
    """The record of one (agent, decoding, mask) over its seeds' runs."""
    rates = [float(np.mean(r["success"])) for r in runs]
    success = np.concatenate([r["success"] for r in runs]).astype(bool)
    paths = np.concatenate([r["path_length"] for r in runs])[success]
    return {
        "success_rate": dict(mean_sd(rates), per_seed=rates),
        "collision_rate": float(np.mean(np.concatenate([r["collided"] for r in runs]))),
        "timeout_rate": float(np.mean(np.concatenate([r["timed_out"] for r in runs]))),
        "path_length_m": mean_sd(paths),
    }


def _difference(diff, valid=None, scale: float = 1.0, bound: float | None = None) -> dict:
    """``{"mean", "ci95", "p"}`` of :func:`seed_episode_difference` (times ``scale``; the
    interval kept within ``±bound``, where the difference itself must lie), or nulls when there
    is too little to test."""
    found = seed_episode_difference(diff, valid)
    if found is None:
        return {"mean": None, "ci95": None, "p": None}
    low, high = scale * found.ci95[0], scale * found.ci95[1]
    if bound is not None:
        low, high = max(low, -bound), min(high, bound)
    return {"mean": scale * found.mean, "ci95": [low, high], "p": found.p}


def _paired(a: str, b: str, decoding: str, mask: str, runs_a, runs_b, seed: int) -> dict:
    """One pair of agents on the same episodes: McNemar per seed and pooled, the success
    difference over seeds and episodes (points), and the path lengths on the episodes both
    agents solve (pooled, and their difference over seeds and episodes).

    ``p_adjusted`` stays None here: the verdicts adjust their tests together
    (``report.verdicts``).
    """
    success_a = np.stack([r["success"] for r in runs_a]).astype(bool)  # (S, E)
    success_b = np.stack([r["success"] for r in runs_b]).astype(bool)
    a_only = np.sum(success_a & ~success_b, axis=1)
    b_only = np.sum(success_b & ~success_a, axis=1)
    both = success_a & success_b
    path_a = np.stack([r["path_length"] for r in runs_a]).astype(np.float64)
    path_b = np.stack([r["path_length"] for r in runs_b]).astype(np.float64)
    success_diff = _difference(success_a.astype(float) - success_b, scale=100.0, bound=100.0)
    path_diff = _difference(path_a - path_b, both)
    return {
        "a": a,
        "b": b,
        "decoding": decoding,
        "mask": mask,
        "mcnemar_p": mcnemar_exact(int(a_only.sum()), int(b_only.sum())),
        "mcnemar_p_per_seed": [mcnemar_exact(int(x), int(y)) for x, y in zip(a_only, b_only)],
        "a_only": int(a_only.sum()),
        "b_only": int(b_only.sum()),
        "success_diff": dict(success_diff, p_adjusted=None),
        "path_diff_m": dict(path_diff, p_adjusted=None),
        "joint_path_length_m": {
            "n": int(both.sum()),
            "a": mean_sd(path_a[both])["mean"],
            "b": mean_sd(path_b[both])["mean"],
            "diff_ci95": bootstrap_mean_ci(path_a[both] - path_b[both], seed=seed),
        },
    }


def _agents_section(config, masks, outcomes, names) -> dict:
    """``{agent: {decoding: {mask: stats}}}`` for the agents ``names``, over their seeds."""
    runs = lambda agent, d, m: _runs(outcomes, config.seeds, agent, d, m)
    agents = {
        agent: {d: {m: _outcome_stats(runs(agent, d, m)) for m in masks} for d in DECODINGS}
        for agent in names
    }
    for d in DECODINGS:
        for m in masks:
            agents["expert"][d][m]["episodes"] = config.expert_episodes
    return agents


def _paired_section(config, masks, seed, outcomes, names) -> list[dict]:
    """Every pair of the agents ``names`` on the same episodes, under every decoding and
    mask."""

    def pair_runs(agent, other, d, m):
        return _pair_runs(outcomes, config, agent, other, d, m)

    return [
        _paired(a, b, d, m, pair_runs(a, b, d, m), pair_runs(b, a, d, m), seed)
        for d in DECODINGS
        for m in masks
        for i, a in enumerate(names)
        for b in names[i + 1 :]
    ]


def _efficiency_section(config, seed, pipelines, outcomes) -> dict:
    """The data-efficiency sweep: IRL's and BC's success per number of demonstrations over the
    seeds that ran it, and the two paired at each number."""
    counts = sorted({n for p in pipelines for n in p["efficiency"]})
    swept = [k for k in range(config.seeds) if pipelines[k]["efficiency"]]
    mask = config.efficiency_mask
    sweep = lambda agent, d: [outcomes[(agent, d, k, mask)] for k in swept]
    efficiency = {"demos": counts, "mask": mask, "seeds": swept}
    for family in ("irl", "bc"):
        efficiency[family] = [
            {
                "n": n,
                **{d: _outcome_stats(sweep(f"{family}@{n}", d))["success_rate"] for d in DECODINGS},
            }
            for n in counts
        ]
    efficiency["paired"] = [
        dict(
            _paired(
                f"irl@{n}", f"bc@{n}", d, mask, sweep(f"irl@{n}", d), sweep(f"bc@{n}", d), seed
            ),
            n=n,
        )
        for n in counts
        for d in DECODINGS
    ]
    return efficiency


def _protocol_section(config, masks, seed, eval_seed) -> dict:
    """The study's settings."""
    return {
        "seeds": config.seeds,
        "first_seed": seed,
        "eval_seed": eval_seed,
        "heldout_episodes": config.episodes,
        "expert_episodes": config.expert_episodes,
        "train_episodes": config.train_episodes,
        "demonstrator": f"expert, {config.styles} styles, oracle mask",
        "decodings": list(DECODINGS),
        "masks": list(masks),
        "posterior_draws": config.posterior_draws,
        "nuts": {
            "chains": config.chains,
            "warmup": config.warmup,
            "samples": config.samples,
            "eta": "sampled",
        },
        "bc_grid": config.bc_grid,
        "inference": INFERENCE,
        "config": dataclasses.asdict(config),
    }


def _seeds_section(seed, pipelines) -> list[dict]:
    """Each seed's fit (parameters, posterior, diagnostics), its path agent's fit (parameters,
    diagnostics), on the hydraulic machine its dynamic-lookahead fit's (``dynamic_fit``), and
    BC's chosen configuration."""
    grid = lambda p: fileio.read_json(os.path.join(p["folder"], "bc", "grid.json"), "study BC grid")
    seeds = []
    for k, p in enumerate(pipelines):
        entry = {
            "k": k,
            "seed": seed + k,
            "fit": {key: p["fit"][key] for key in ("params", "posterior", "diagnostics")},
            "path_fit": {key: p["path_fit"][key] for key in ("params", "diagnostics")},
        }
        if "dynamic_fit" in p:
            entry["dynamic_fit"] = {
                key: p["dynamic_fit"][key] for key in ("params", "posterior", "diagnostics")
            }
        seeds.append(dict(entry, bc=grid(p)["best"]))
    return seeds


def study_record(
    config, masks, seed, eval_seed, pipelines, outcomes, dynamics: str = "servo"
) -> dict:
    """The ``study.json`` record from the runs' outcomes.

    Args:
      config: the ``StudyConfig``.
      masks: the mask variants evaluated.
      seed, eval_seed: the first pipeline seed and the held-out set's.
      pipelines: per seed, ``{"folder", "fit", "efficiency"}`` as ``study`` built them.
      outcomes: ``{(agent, decoding, seed k, mask): {"success", "collided", "timed_out",
        "path_length"}}`` per held-out episode (the expert's under seed 0).
      dynamics: the machine the study ran on (``protocol.dynamics``; its agents,
        ``study_agents``).
    """
    names = study_agents(dynamics)
    agents = _agents_section(config, masks, outcomes, names)
    paired = _paired_section(config, masks, seed, outcomes, names)
    efficiency = _efficiency_section(config, seed, pipelines, outcomes)
    record = {
        "protocol": dict(_protocol_section(config, masks, seed, eval_seed), dynamics=dynamics),
        "seeds": _seeds_section(seed, pipelines),
        "agents": agents,
        "paired": paired,
        "data_efficiency": efficiency,
    }
    if config.human:
        record["human_source"] = human_source_record(config, seed, pipelines, outcomes)
    return record


def human_source_record(config, seed: int, pipelines, outcomes) -> dict:
    """The ``human_source`` section of ``study.json``: the human-like operator's agents.

    Its learners are paired with each other and with the expert source's ``irl``, ``irl_path``
    and ``bc`` (the same held-out episodes), under ``config.human_masks`` and both decodings;
    the operator itself is a reference row (its own sampled decoding). ``bar`` is the target for
    the added modules, ``path_bar`` the path agent's (each with its ``target`` in words), ``met``
    or not, where ``no_obstacles`` was evaluated.
    """
    masks = config.human_masks
    learners = HUMAN_AGENTS[:-1]
    agents = {
        agent: {
            d: {m: _outcome_stats(_runs(outcomes, config.seeds, agent, d, m)) for m in masks}
            for d in DECODINGS
        }
        for agent in learners
    }
    agents["human"] = {
        "sample": {
            m: dict(
                _outcome_stats(_runs(outcomes, config.seeds, "human", "sample", m)),
                episodes=config.expert_episodes,
            )
            for m in masks
        }
    }
    pairs = [(a, b) for i, a in enumerate(learners) for b in learners[i + 1 :]]
    pairs += [("human_irl", "irl"), ("human_bc", "bc"), ("human_irl_added", "irl")]
    pairs += [("human_irl_path", "irl_path")]
    paired = [
        _paired(
            a,
            b,
            d,
            m,
            _pair_runs(outcomes, config, a, b, d, m),
            _pair_runs(outcomes, config, b, a, d, m),
            seed,
        )
        for d in DECODINGS
        for m in masks
        for a, b in pairs
    ]
    return {
        "demonstrator": f"human-like operator, {config.styles} styles, oracle mask",
        "masks": list(masks),
        "module_sets": {agent: list(names) for agent, names in HUMAN_MODULE_SETS.items()},
        "seeds": [
            {
                "k": k,
                "demos": p["human"]["demos"],
                "fits": {
                    agent: {key: fit[key] for key in ("params", "diagnostics")}
                    for agent, fit in p["human"]["fits"].items()
                },
            }
            for k, p in enumerate(pipelines)
        ],
        "agents": agents,
        "paired": paired,
        "bar": _bar(BAR, agents, masks),
        "path_bar": _bar(PATH_BAR, agents, masks),
    }


def _bar(spec: dict, agents: dict, masks) -> dict:
    """A target's record: ``spec``, its ``target`` in words, whether it was ``met`` (None where
    its mask was not evaluated) and the figures it was judged on."""
    bar = dict(spec, target=bar_target(spec), met=None)
    if spec["mask"] in masks:
        entry = agents[spec["agent"]][spec["decoding"]][spec["mask"]]
        bar["success"] = entry["success_rate"]["mean"]
        bar["collisions"] = entry["collision_rate"]
        bar["met"] = bool(
            bar["success"] >= spec["success_at_least"]
            and bar["collisions"] <= spec["collisions_at_most"]
        )
    return bar
