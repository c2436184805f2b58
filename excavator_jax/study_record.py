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

from excavator_jax import fileio
from excavator_jax.policy import DECODINGS
from excavator_jax.stats import bootstrap_mean_ci, mcnemar_exact, mean_sd

__all__ = ["AGENTS", "study_record"]

#: The agents of the study, in report order.
AGENTS: tuple[str, ...] = (
    "irl",
    "irl_posterior",
    "irl_prior",
    "irl_target_only",
    "irl_obstacle_only",
    "bc",
    "bc_features",
    "expert",
)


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


def _paired(a: str, b: str, decoding: str, mask: str, runs_a, runs_b, seed: int) -> dict:
    """McNemar per seed and pooled; path lengths on the episodes both agents solve."""
    a_only, b_only, per_seed, path_a, path_b = 0, 0, [], [], []
    for ra, rb in zip(runs_a, runs_b, strict=True):
        sa, sb = ra["success"].astype(bool), rb["success"].astype(bool)
        ka, kb = int(np.sum(sa & ~sb)), int(np.sum(sb & ~sa))
        a_only, b_only = a_only + ka, b_only + kb
        per_seed.append(mcnemar_exact(ka, kb))
        both = sa & sb
        path_a.append(ra["path_length"][both])
        path_b.append(rb["path_length"][both])
    path_a, path_b = np.concatenate(path_a), np.concatenate(path_b)
    return {
        "a": a,
        "b": b,
        "decoding": decoding,
        "mask": mask,
        "mcnemar_p": mcnemar_exact(a_only, b_only),
        "mcnemar_p_per_seed": per_seed,
        "a_only": a_only,
        "b_only": b_only,
        "joint_path_length_m": {
            "n": int(path_a.size),
            "a": mean_sd(path_a)["mean"],
            "b": mean_sd(path_b)["mean"],
            "diff_ci95": bootstrap_mean_ci(path_a - path_b, seed=seed),
        },
    }


def study_record(config, masks, seed, eval_seed, pipelines, outcomes) -> dict:
    """The ``study.json`` record from the runs' outcomes.

    Args:
      config: the ``StudyConfig``.
      masks: the mask variants evaluated.
      seed, eval_seed: the first pipeline seed and the held-out set's.
      pipelines: per seed, ``{"folder", "fit", "efficiency"}`` as ``study`` built them.
      outcomes: ``{(agent, decoding, seed k, mask): {"success", "collided", "timed_out",
        "path_length"}}`` per held-out episode (the expert's under seed 0).
    """
    seeds = range(config.seeds)
    runs = lambda agent, d, m: [
        outcomes[(agent, d, k, m)] for k in ([0] if agent == "expert" else seeds)
    ]
    agents = {
        agent: {d: {m: _outcome_stats(runs(agent, d, m)) for m in masks} for d in DECODINGS}
        for agent in AGENTS
    }
    for d in DECODINGS:
        for m in masks:
            agents["expert"][d][m]["episodes"] = config.expert_episodes
    cut = lambda r: {f: v[: config.expert_episodes] for f, v in r.items()}

    def pair_runs(agent, other, d, m):
        """The runs of ``agent`` paired with ``other``'s, one per seed: the expert's one run
        stands beside every seed's, on the episodes the expert played."""
        if agent == "expert":
            return [cut(outcomes[("expert", d, 0, m)])] * config.seeds
        own = runs(agent, d, m)
        return [cut(r) for r in own] if other == "expert" else own

    paired = [
        _paired(a, b, d, m, pair_runs(a, b, d, m), pair_runs(b, a, d, m), seed)
        for d in DECODINGS
        for m in masks
        for i, a in enumerate(AGENTS)
        for b in AGENTS[i + 1 :]
    ]
    counts = sorted({n for p in pipelines for n in p["efficiency"]})
    swept = [k for k in seeds if pipelines[k]["efficiency"]]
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
    return {
        "protocol": {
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
            "config": dataclasses.asdict(config),
        },
        "seeds": [
            {
                "k": k,
                "seed": seed + k,
                "fit": {key: p["fit"][key] for key in ("params", "posterior", "diagnostics")},
                "bc": fileio.read_json(
                    os.path.join(p["folder"], "bc", "grid.json"), "study BC grid"
                )["best"],
            }
            for k, p in enumerate(pipelines)
        ],
        "agents": agents,
        "paired": paired,
        "data_efficiency": efficiency,
    }
