"""The paper's protocol end to end, and more: ``excavator-jax reproduce``.

Stages (each shown with a progress bar and timed):

1. scenarios: the paper's 70 LHS episodes (40 train, 30 eval) and further LHS episodes;
2. expert demonstrations on the 40 training scenarios, from several demonstrator styles;
3. the modular-IRL posterior by NUTS, η sampled with r and γ (trace plot like the paper's
   Figure 2);
4. the BC grid search (the paper's 81 configurations) and the chosen model;
5. evaluation of the IRL, BC and expert agents on the 30 eval episodes, and of IRL and BC on the
   further LHS episodes (the expert on a subset);
6. ``results.json`` and ``report.md`` with figures.

Every stage writes its output into ``DIR/stages``; a rerun with the same arguments continues from
the finished stages (so a killed run resumes), and its results equal an uninterrupted run's.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from excavator_jax import (
    bc,
    evaluation,
    expert,
    features,
    fileio,
    inference,
    irl,
    pipeline,
    plots,
    policies,
)
from excavator_jax import demos as demos_lib
from excavator_jax.env import default_env
from excavator_jax.modules import default_modules, modules_by_name
from excavator_jax.policy import DECODINGS
from excavator_jax.scenarios import load_scenarios, paper_split, sample_scenarios, save_scenarios
from excavator_jax.stages import Stages, remove, timed, versions


@dataclasses.dataclass(frozen=True)
class ReproduceConfig:
    """Counts of the protocol. ``quick()`` keeps every stage and output at smaller sizes.

    Every agent runs under both decodings, so the further LHS set is 2,000 episodes (a 95 %
    interval of about ±2 points on a success rate); ``excavator-jax study`` is the instrument
    for the paper's claims (seeds, masks, ablations, paired tests on 1,000 shared episodes).
    """

    lhs_episodes: int = 2_000
    expert_lhs_episodes: int = 500
    styles: int = 3
    chains: int = 4
    warmup: int = 200  # after each chain's mode search (inference.fit_nuts' default)
    samples: int = 1_000
    bc_grid: str = "paper"
    chunk_size: int = 1024
    slots: int = 256

    @staticmethod
    def quick() -> ReproduceConfig:
        return ReproduceConfig(
            lhs_episodes=64,
            expert_lhs_episodes=16,
            styles=2,
            chains=2,
            warmup=200,
            samples=200,
            bc_grid="quick",
            chunk_size=64,
            slots=64,
        )


def _eval_json(stages, name, policy, scenarios, seed, env, config, trajectories=False, mask=None):
    """Evaluate (resuming from finished chunks) into ``DIR/stages/eval_NAME.json`` and its CSV;
    with ``trajectories`` the joint paths go to ``traj_NAME.npz`` for the figures."""
    path = stages.path(f"eval_{name}.json")
    if not os.path.exists(path):
        partial = stages.path(f"eval_{name}.partial")
        start = time.perf_counter()
        out = evaluation.rollout_episodes(
            policy,
            scenarios,
            seed,
            env=env,
            chunk_size=config.chunk_size,
            slots=config.slots,
            trajectories=trajectories,
            checkpoint=partial,
            mask=mask,
        )
        results, traj = out if trajectories else (out, None)
        if traj is not None:
            with fileio.atomic_open(stages.path(f"traj_{name}.npz")) as f:
                np.savez(f, qpos=traj.qpos, lengths=results.decisions)
        timing = {"total": round(time.perf_counter() - start, 3)}
        summary = evaluation.summarize(
            results, policy.name, timing, policy.decoding, mask or env.config.mask
        )
        summary["success"] = results.success.astype(int).tolist()
        summary["collided"] = results.collided.astype(int).tolist()
        evaluation.write_evaluation(path, summary, results)
        remove(partial)
    with open(path) as f:
        return json.load(f)


def reproduce(
    out_dir: str = "results",
    *,
    quick: bool = False,
    seed: int = 0,
    progress: bool = True,
    mask: str | None = None,
    modules=None,
) -> dict[str, Any]:
    """Run the protocol; write ``results.json``, ``report.md`` and figures into ``out_dir``.

    Every agent (IRL, its target-only ablation, BC, the expert) is evaluated under both
    decodings on the same episodes; ``paper`` and ``lhs`` hold each agent's own decoding (IRL
    and the expert sample, BC takes the argmax), ``decoding`` both. The demonstrations are
    recorded under the ``oracle`` mask (a demonstrator is competent); ``mask`` is the
    evaluations' (``EnvConfig.mask`` by default).

    Args:
      modules: the IRL reward's modules, names of ``modules.available_modules()`` (a sequence or
        one comma-separated string); the paper's two when None.

    Returns:
      The ``results.json`` record.
    """
    config = ReproduceConfig.quick() if quick else ReproduceConfig()
    chosen = default_modules() if modules is None else modules_by_name(modules)
    os.makedirs(out_dir, exist_ok=True)
    fileio.check_writable(os.path.join(out_dir, "results.json"))
    args = {"quick": quick, "seed": seed, "mask": mask, "config": dataclasses.asdict(config)}
    if modules is not None:
        args["modules"] = [m.name for m in chosen]
    stages = Stages(out_dir, args)
    env = default_env()
    start = time.perf_counter()
    bar = tqdm(total=8, desc="reproduce", disable=not progress, unit="stage")

    with timed(stages, "scenarios", bar):
        if not stages.done("lhs.npz"):
            train, test = paper_split(seed)
            save_scenarios(stages.path("train.npz"), train)
            save_scenarios(stages.path("eval.npz"), test)
            save_scenarios(stages.path("lhs.npz"), sample_scenarios(config.lhs_episodes, seed + 1))
        train = load_scenarios(stages.path("train.npz"))
        test = load_scenarios(stages.path("eval.npz"))
        lhs = load_scenarios(stages.path("lhs.npz"))

    with timed(stages, "expert_demos", bar):
        if not stages.done("demos.npz"):
            recorded = expert.collect_expert_demos(
                env, train, seed, styles=config.styles, chunk_size=config.chunk_size
            )
            demos_lib.save_demos(stages.path("demos.npz"), recorded)
        recorded = demos_lib.load_demos(stages.path("demos.npz"))

    with timed(stages, "fit", bar):
        fit_path = stages.path("fit.json")
        if not os.path.exists(fit_path):
            result, record = pipeline.fit_demos(
                recorded,
                chosen,
                env=env,
                chains=config.chains,
                warmup=config.warmup,
                samples=config.samples,
                seed=seed,
                progress=progress,
                sample_eta=True,
            )
            inference.plot_traces(result, os.path.join(out_dir, "fig_traces.png"))
            inference.write_fit(fit_path, result, record)
        with open(fit_path) as f:
            fit = json.load(f)

    with timed(stages, "bc", bar):
        bc_dir = stages.path("bc")
        grid_path = stages.path("bc_grid.json")
        if not os.path.exists(grid_path):
            grid = bc.train_bc_from_demos(recorded, bc_dir, grid=config.bc_grid, seed=seed)
            fileio.write_json(grid_path, grid)
        with open(grid_path) as f:
            bc_grid = json.load(f)

    theta, modules = inference.params_from_json(fit)
    stored = fit.get("data", {}).get("lookahead")
    lookahead = None if stored is None else features.lookahead_from_dict(stored)
    # The target-only ablation exists when the reward has the targeted-placement module.
    ablate = "targeted_placement" in [m.name for m in modules]

    def agents(decoding: str) -> dict:
        """The compared agents under one decoding (decoding is data: no new compilation)."""
        out = {"irl": policies.policy_from_spec(f"irl:{fit_path}", env, decoding=decoding)}
        if ablate:
            target_only = irl.single_module_theta(theta, modules, "targeted_placement")
            out["irl_target_only"] = irl.irl_policy(
                env, target_only, modules, decoding=decoding, lookahead_config=lookahead
            )
        out["bc"] = policies.policy_from_spec(f"bc:{bc_dir}", env, decoding=decoding)
        out["expert"] = expert.styled_expert_policy(env, [expert.ExpertStyle()], decoding=decoding)
        return out

    run = lambda name, policy, scenarios, trajectories=False: _eval_json(
        stages, name, policy, scenarios, seed, env, config, trajectories, mask
    )
    by_decoding = {d: {"paper": {}, "lhs": {}} for d in DECODINGS}
    with timed(stages, "evaluate_paper", bar):
        for d in DECODINGS:
            for name, policy in agents(d).items():
                by_decoding[d]["paper"][name] = run(f"paper_{name}_{d}", policy, test, True)

    with timed(stages, "evaluate_lhs", bar):
        for d in DECODINGS:
            for name, policy in agents(d).items():
                episodes = lhs[: config.expert_lhs_episodes] if name == "expert" else lhs
                by_decoding[d]["lhs"][name] = run(f"lhs_{name}_{d}", policy, episodes)
    # Each agent's own decoding, as the paper's table reports it.
    own = {"irl": "sample", "irl_target_only": "sample", "bc": "greedy", "expert": "sample"}
    own = {name: d for name, d in own.items() if name in by_decoding[d]["paper"]}
    paper = {name: by_decoding[d]["paper"][name] for name, d in own.items()}
    lhs_eval = {name: by_decoding[d]["lhs"][name] for name, d in own.items()}

    with timed(stages, "figures", bar):
        _figures(out_dir, stages, env, test, lhs, paper, lhs_eval)

    bar.close()
    this_run = time.perf_counter() - start
    stages.add_time("total", this_run)
    timing = dict(stages.timing, this_run=round(this_run, 3))
    strip = lambda d: {k: v for k, v in d.items() if k not in ("success", "collided")}
    results = {
        "protocol": {
            "train_episodes": len(train),
            "eval_episodes": len(test),
            "lhs_episodes": len(lhs),
            "expert_lhs_episodes": min(config.expert_lhs_episodes, len(lhs)),
            "styles": config.styles,
            "seed": seed,
            "scenario_seeds": {"paper_split": seed, "lhs": seed + 1},
            "quick": quick,
        },
        "paper": {k: strip(v) for k, v in paper.items()},
        "lhs": {k: strip(v) for k, v in lhs_eval.items()},
        "decoding": {
            d: {part: {k: strip(v) for k, v in runs.items()} for part, runs in parts.items()}
            for d, parts in by_decoding.items()
        },
        "fit": fit,
        "bc_grid": bc_grid,
        "timing_s": timing,
        "versions": versions(),
    }
    fileio.write_json(os.path.join(out_dir, "results.json"), results)
    with fileio.atomic_open(os.path.join(out_dir, "report.md"), "w") as f:
        f.write(report_markdown(results))
    return results


def _figures(out_dir, stages, env, test, lhs, paper, lhs_eval):
    # The evaluation episodes' own joint paths, as the evaluation recorded them.
    qpos = {}
    for name in ("expert", "irl"):
        with np.load(stages.path(f"traj_paper_{name}_sample.npz")) as f:  # their own decoding
            qpos[name] = (f["qpos"], f["lengths"])
    ok = {name: np.asarray(paper[name]["success"], bool) for name in ("expert", "irl")}
    # Figure 3: expert vs IRL in one evaluation episode both agents finish.
    both = np.flatnonzero(ok["expert"] & ok["irl"])
    index = int(both[0]) if both.size else 0
    paths = {name: plots.bucket_path(env, q[index], int(n[index])) for name, (q, n) in qpos.items()}
    plots.plot_trajectories(
        env,
        test[index],
        paths,
        os.path.join(out_dir, "fig_trajectories.png"),
        f"evaluation episode {index}",
    )
    # Figure 4: IRL failures.
    q, lengths = qpos["irl"]
    collided = np.asarray(paper["irl"]["collided"], bool)
    cases = []
    for i in np.flatnonzero(~ok["irl"])[:4]:
        outcome = "collision" if collided[i] else "timeout"
        cases.append((test[int(i)], q[i, : int(lengths[i])], f"episode {i}: {outcome}"))
    plots.plot_failures(env, cases, os.path.join(out_dir, "fig_failures.png"))
    # Success against scene difficulty on the LHS episodes.
    rock_r = np.hypot(lhs.rock_xy[:, 0], lhs.rock_xy[:, 1])
    from excavator_jax.scene import arm_points

    bucket_r = np.hypot(*np.asarray(arm_points(np.asarray(lhs.start_qpos), env.arm)[:, 3, :2]).T)
    measures = {
        "rock's radial offset from the bucket's start radius (m)": np.abs(rock_r - bucket_r),
        "rover speed (m/s)": np.asarray(lhs.rover_speed),
    }
    bins = {}
    for label, x in measures.items():
        edges = np.quantile(x, np.linspace(0, 1, 6))
        centres = 0.5 * (edges[1:] + edges[:-1])
        rates = {}
        for agent in ("irl", "bc"):
            ok = np.asarray(lhs_eval[agent]["success"], float)
            which = np.clip(np.digitize(x, edges[1:-1]), 0, 4)
            rates[agent] = np.array(
                [ok[which == b].mean() if np.any(which == b) else np.nan for b in range(5)]
            )
        bins[label] = (centres, rates)
    plots.plot_difficulty(bins, os.path.join(out_dir, "fig_difficulty.png"))


def _rate(s: dict) -> str:
    lo, hi = s["success_ci95"]
    return f"{s['success_rate']:.0%} [{lo:.0%}, {hi:.0%}]"


def _path(s: dict) -> str:
    p = s["path_length_m"]
    return "–" if p["mean"] is None else f"{p['mean']:.2f} ({p['sd']:.2f})"


def report_markdown(results: dict) -> str:
    """The report: every number in it comes from ``results``."""
    paper, lhs, fit, grid = results["paper"], results["lhs"], results["fit"], results["bc_grid"]
    proto = results["protocol"]
    lines = [
        "# excavator_jax reproduction report",
        "",
        f"Protocol: {proto['train_episodes']} training and {proto['eval_episodes']} evaluation LHS "
        f"episodes (seed {proto['seed']}), expert demonstrations from {proto['styles']} styles, "
        f"plus {proto['lhs_episodes']} further LHS episodes"
        + (" (quick run: reduced counts)." if proto["quick"] else "."),
        "",
        "## The paper's table, side by side (30 evaluation episodes)",
        "",
        "| agent | success, paper | success, ours [95 % CI] | path length m, paper | path length m, ours |",
        "| --- | --- | --- | --- | --- |",
        f"| IRL | 73 % | {_rate(paper['irl'])} | 15.71 (3.91) | {_path(paper['irl'])} |",
        f"| BC | 30 % | {_rate(paper['bc'])} | 17.98 (4.61) | {_path(paper['bc'])} |",
        f"| expert | – | {_rate(paper['expert'])} | – | {_path(paper['expert'])} |",
        "",
        "Path length: mean (SD) over successful episodes.",
        "",
        f"## {proto['lhs_episodes']} further LHS episodes",
        "",
        "| agent | episodes | success [95 % CI] | collisions | timeouts | path length m | median decisions |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in lhs:
        s = lhs[name]
        lines.append(
            f"| {name} | {s['n_episodes']} | {_rate(s)} | {s['collision_rate']:.1%} | "
            f"{s['timeout_rate']:.1%} | {_path(s)} | {s['decisions']['median']:.0f} |"
        )
    lines += [
        "",
        "Each agent above decodes as it is usually deployed (IRL and the expert sample, BC takes",
        "its argmax), as the paper compared them. The same agents under one decoding each:",
        "",
        "## Both decodings, same episodes",
        "",
        "| agent | decoding | 30 evaluation episodes | LHS episodes | collisions (LHS) | timeouts (LHS) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name in lhs:
        for d, parts in results["decoding"].items():
            s, t = parts["paper"][name], parts["lhs"][name]
            lines.append(
                f"| {name} | {d} | {_rate(s)} | {_rate(t)} | {t['collision_rate']:.1%} | "
                f"{t['timeout_rate']:.1%} |"
            )
    lines += [
        "",
        f"Action mask of the evaluations: `{lhs['irl']['mask']}` (the demonstrations: `oracle`).",
        "`excavator-jax study` tests the paper's claims over seeds, masks and ablations, with",
        "paired tests on shared episodes.",
    ]
    post = fit["posterior"]
    diag = fit["diagnostics"]
    lines += [
        "",
        "## Posterior (NUTS)",
        "",
        "| module | r mean [q05, q95] | γ mean [q05, q95] |",
        "| --- | --- | --- |",
    ]
    for i, m in enumerate(fit["modules"]):
        r, g = post["r"], post["gamma"]
        lines.append(
            f"| {m['name']} ({m['distance']}: {', '.join(m['objects'])}) | "
            f"{r['mean'][i]:.3f} [{r['q05'][i]:.3f}, {r['q95'][i]:.3f}] | "
            f"{g['mean'][i]:.3f} [{g['q05'][i]:.3f}, {g['q95'][i]:.3f}] |"
        )
    lines += [
        "",
        f"η = {fit['params']['eta']:.4g}; R̂ max {diag['rhat_max']:.4f}, bulk ESS min "
        f"{diag['ess_bulk_min']:.0f}, {diag['divergences']} divergences, {diag['chains']} chains × "
        f"({diag['warmup']} warm-up + {diag['samples']} draws), on {fit['data']['timesteps']} "
        f"timesteps of {fit['data']['episodes']} episodes.",
        "",
        "![chains](fig_traces.png)",
        "",
        "## BC grid search",
        "",
        f"Selected: {json.dumps(grid['best'])}",
        "",
        "| dropout | learning rate | width | depth | val. loss | val. accuracy |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for row in grid["table"]:
        lines.append(
            f"| {row['dropout']} | {row['learning_rate']:g} | {row['width']} | {row['depth']} | "
            f"{row['val_loss']:.4f} | {row['val_accuracy']:.3f} |"
        )
    lines += [
        "",
        "## Figures",
        "",
        "Expert and IRL agent in one evaluation episode (the paper's Figure 3):",
        "",
        "![trajectories](fig_trajectories.png)",
        "",
        "IRL failures (the paper's Figure 4):",
        "",
        "![failures](fig_failures.png)",
        "",
        "Success rate against scene difficulty on the further LHS episodes:",
        "",
        "![difficulty](fig_difficulty.png)",
        "",
        "## Timing (s)",
        "",
        "Seconds spent on each stage over every run that worked on it (a resumed run adds its",
        "part); `total` is their run time, `this_run` the last invocation's.",
        "",
        "| stage | seconds |",
        "| --- | --- |",
    ]
    lines += [f"| {k} | {v} |" for k, v in results["timing_s"].items()]
    v = results["versions"]
    lines += [
        "",
        f"Machine: {v['machine']}; "
        + ", ".join(f"{k} {val}" for k, val in v.items() if k != "machine"),
        "",
    ]
    return "\n".join(lines)
