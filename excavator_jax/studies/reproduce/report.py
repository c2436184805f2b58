"""The words and figures of ``reproduce``: ``report.md`` and the paper's figures.

Every number of the report comes from the ``results.json`` record; the figures read the
evaluation episodes' joint paths that the evaluation stage kept (``DIR/stages/traj_*.npz``).
"""

from __future__ import annotations

import json
import os

import numpy as np

from excavator_jax.sim.scene import arm_points_on_host
from excavator_jax.studies import plots

__all__ = ["report_markdown", "write_figures"]


def write_figures(out_dir, stages, env, test, lhs, paper, lhs_eval) -> None:
    """Figures 3 and 4 of the paper (a shared episode's paths, the IRL agent's failures) and
    success against scene difficulty on the LHS episodes, into ``out_dir``."""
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

    bucket_r = np.hypot(*arm_points_on_host(lhs.start_qpos, env.arm)[:, 3, :2].T)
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


def _paper_table(results: dict) -> list[str]:
    """The protocol in a sentence, and the paper's table beside this run's numbers."""
    paper, proto = results["paper"], results["protocol"]
    return [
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
    ]


def _lhs_table(results: dict) -> list[str]:
    """Every agent on the further LHS episodes, under its own decoding."""
    lhs = results["lhs"]
    lines = [
        "",
        f"## {results['protocol']['lhs_episodes']} further LHS episodes",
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
    return lines


def _decodings_table(results: dict) -> list[str]:
    """Every agent under both decodings on the same episodes, and the evaluations' mask."""
    lhs = results["lhs"]
    lines = [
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
    return lines + [
        "",
        f"Action mask of the evaluations: `{lhs['irl']['mask']}` (the demonstrations: `oracle`).",
        f"The excavator's dynamics: `{results['protocol'].get('dynamics', 'servo')}` (`--dynamics`).",
        "`excavator-jax study` tests the paper's claims over seeds, masks and ablations, with",
        "paired tests on shared episodes.",
    ]


def _posterior_section(fit: dict) -> list[str]:
    """Each module's posterior ``r`` and ``γ``, ``η`` and the sampler's diagnostics."""
    post = fit["posterior"]
    diag = fit["diagnostics"]
    lines = [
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
    return lines + [
        "",
        f"η = {fit['params']['eta']:.4g}; R̂ max {diag['rhat_max']:.4f}, bulk ESS min "
        f"{diag['ess_bulk_min']:.0f}, {diag['divergences']} divergences, {diag['chains']} chains × "
        f"({diag['warmup']} warm-up + {diag['samples']} draws), on {fit['data']['timesteps']} "
        f"timesteps of {fit['data']['episodes']} episodes.",
        "",
        "![chains](fig_traces.png)",
    ]


def _bc_grid_section(grid: dict) -> list[str]:
    """BC's chosen configuration and every configuration's validation loss and accuracy."""
    lines = [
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
    return lines


#: The figures ``write_figures`` draws, with their captions.
_FIGURES = [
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
]


def _timing_section(results: dict) -> list[str]:
    """Each stage's seconds, and the machine and library versions."""
    lines = [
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
    return lines + [
        "",
        f"Machine: {v['machine']}; "
        + ", ".join(f"{k} {val}" for k, val in v.items() if k != "machine"),
        "",
    ]


def report_markdown(results: dict) -> str:
    """The report: every number in it comes from ``results``."""
    return "\n".join(
        _paper_table(results)
        + _lhs_table(results)
        + _decodings_table(results)
        + _posterior_section(results["fit"])
        + _bc_grid_section(results["bc_grid"])
        + _FIGURES
        + _timing_section(results)
    )
