"""The words and figures of a study: ``study.md``, a verdict per claim of the paper, three plots.

Every number in the report comes from the ``study.json`` record (``study_record``). A claim
*holds* when the paired test on shared episodes favours it under every decoding, *does not hold*
when it goes against it under some decoding and for it under none, and is *inconclusive*
otherwise (no significant difference, or the decodings disagree). The significance level is
:data:`ALPHA` on McNemar's exact test pooled over seeds; path lengths compare by the bootstrap
95 % interval of the paired difference on the episodes both agents solve.
"""

from __future__ import annotations

import os

import numpy as np

from excavator_jax.core import fileio

__all__ = ["ALPHA", "CLAIMS", "verdicts", "write_report"]

#: Significance level of the paired tests behind the verdicts.
ALPHA = 0.05

#: The paper's claims the study tests, and the comparison behind each.
CLAIMS: dict[str, str] = {
    "success": "The IRL agent succeeds more often than BC (paper: 73 % against 30 %).",
    "path_length": "The IRL agent's bucket paths are shorter than BC's (15.71 m against 17.98 m).",
    "learned_reward": "The learned reward is what makes the IRL agent work: it beats the prior "
    "θ, each module alone, and a BC network given the same lookahead features.",
    "data_efficiency": "Modular IRL learns from fewer demonstrations than BC (the paper's "
    "motivation).",
    "human_success": "Fitted to the human-like operator (a demonstrator the model does not "
    "mirror), the IRL agent still succeeds more often than BC.",
    "added_modules": "The added modules (joint_limits, body, progress) make the agent fitted to "
    "the human-like operator succeed more often than the paper's two modules.",
    "module:<name>": "Each added module contributes: the added set succeeds more often than the "
    "added set without that module (its ablation).",
}

_ABLATIONS = ("irl_prior", "irl_target_only", "irl_obstacle_only", "bc_features")


def _pair(record: dict, a: str, b: str, decoding: str, mask: str, section: str = "") -> dict:
    """The paired comparison of ``a`` with ``b`` (flipped if recorded as ``b`` with ``a``), from
    ``record["paired"]`` or ``record[section]["paired"]``."""
    for p in (record[section] if section else record)["paired"]:
        if (p["a"], p["b"], p["decoding"], p["mask"]) == (a, b, decoding, mask):
            return p
        if (p["b"], p["a"], p["decoding"], p["mask"]) == (a, b, decoding, mask):
            flipped = dict(p, a=a, b=b, a_only=p["b_only"], b_only=p["a_only"])
            path = dict(p["joint_path_length_m"], a=p["joint_path_length_m"]["b"])
            path["b"] = p["joint_path_length_m"]["a"]
            ci = p["joint_path_length_m"]["diff_ci95"]
            path["diff_ci95"] = None if ci is None else [-ci[1], -ci[0]]
            return dict(flipped, joint_path_length_m=path)
    raise KeyError((a, b, decoding, mask))


def _direction(p: dict) -> int:
    """+1: ``a`` succeeds significantly more often; -1: ``b`` does; 0: no significant split."""
    if p["mcnemar_p"] >= ALPHA:
        return 0
    return 1 if p["a_only"] > p["b_only"] else -1


def _combine(directions: list[int]) -> str:
    if directions and all(d > 0 for d in directions):
        return "holds"
    if any(d < 0 for d in directions) and not any(d > 0 for d in directions):
        return "does not hold"
    return "inconclusive"


def _success_evidence(p: dict) -> str:
    return (
        f"{p['decoding']}: {p['a']} alone {p['a_only']}, {p['b']} alone {p['b_only']}, "
        f"McNemar p = {p['mcnemar_p']:.2g}"
    )


def verdicts(record: dict) -> list[dict]:
    """One verdict per claim and mask variant: ``{"claim", "mask", "verdict", "evidence"}``."""
    out = []
    decodings = record["protocol"]["decodings"]
    for mask in record["protocol"]["masks"]:
        pairs = [_pair(record, "irl", "bc", d, mask) for d in decodings]
        out.append(
            {
                "claim": "success",
                "mask": mask,
                "verdict": _combine([_direction(p) for p in pairs]),
                "evidence": "; ".join(_success_evidence(p) for p in pairs),
            }
        )
        signs, evidence = [], []
        for p in pairs:
            path = p["joint_path_length_m"]
            ci = path["diff_ci95"]
            if ci is None:
                signs.append(0)
                evidence.append(f"{p['decoding']}: no episode both solve")
                continue
            signs.append(1 if ci[1] < 0 else -1 if ci[0] > 0 else 0)
            evidence.append(
                f"{p['decoding']}: {path['n']} episodes both solve, IRL {path['a']:.2f} m, BC "
                f"{path['b']:.2f} m, difference 95 % CI [{ci[0]:.2f}, {ci[1]:.2f}] m"
            )
        out.append(
            {
                "claim": "path_length",
                "mask": mask,
                "verdict": _combine(signs),
                "evidence": "; ".join(evidence),
            }
        )
        ablations = [_pair(record, "irl", b, d, mask) for b in _ABLATIONS for d in decodings]
        out.append(
            {
                "claim": "learned_reward",
                "mask": mask,
                "verdict": _combine([_direction(p) for p in ablations]),
                "evidence": "; ".join(f"vs {p['b']} ({_success_evidence(p)})" for p in ablations),
            }
        )
    out += _human_verdicts(record)
    eff = record["data_efficiency"]
    if eff["demos"]:
        smallest = [p for p in eff["paired"] if p["n"] == eff["demos"][0]]
        out.append(
            {
                "claim": "data_efficiency",
                "mask": eff["mask"],
                "verdict": _combine([_direction(p) for p in smallest]),
                "evidence": f"{eff['demos'][0]} demonstrations, seeds {eff['seeds']}: "
                + "; ".join(_success_evidence(p) for p in smallest),
            }
        )
    return out


def _human_verdicts(record: dict) -> list[dict]:
    """The human source's claims, per mask it was evaluated under (none without it)."""
    source = record.get("human_source")
    if source is None:
        return []
    decodings = record["protocol"]["decodings"]
    out = []
    for mask in source["masks"]:

        def pair(a, b, mask=mask):
            return [_pair(record, a, b, d, mask, "human_source") for d in decodings]

        claims = [("human_success", pair("human_irl", "human_bc"), "")]
        bar = source["bar"]
        note = ""
        if bar["met"] is not None and bar["mask"] == mask:
            note = (
                f"; target ({bar['decoding']}: success ≥ {bar['success_at_least']:.0%}, "
                f"collisions ≤ {bar['collisions_at_most']:.0%}): "
                f"{'met' if bar['met'] else 'missed'}, {bar['success']:.1%} success, "
                f"{bar['collisions']:.1%} collisions"
            )
        claims.append(("added_modules", pair("human_irl_added", "human_irl"), note))
        for agent in source["module_sets"]:
            if agent.startswith("human_irl_added-"):
                module = agent.removeprefix("human_irl_added-")
                claims.append((f"module:{module}", pair("human_irl_added", agent), ""))
        for claim, pairs, note in claims:
            out.append(
                {
                    "claim": claim,
                    "mask": mask,
                    "verdict": _combine([_direction(p) for p in pairs]),
                    "evidence": "; ".join(_success_evidence(p) for p in pairs) + note,
                }
            )
    return out


def _rate(stats: dict) -> str:
    s = stats["success_rate"]
    return f"{s['mean']:.0%} ± {s['sd']:.0%}"


def _table(record: dict, decoding: str, section: str = "") -> list[str]:
    part = record[section] if section else record
    masks = part["masks"] if section else record["protocol"]["masks"]
    lines = [
        "| agent | " + " | ".join(masks) + " |",
        "| --- | " + " | ".join("---" for _ in masks) + " |",
    ]
    for agent, by_decoding in part["agents"].items():
        if decoding not in by_decoding:
            continue
        cells = []
        for m in masks:
            s = by_decoding[decoding][m]
            cells.append(
                f"{_rate(s)} (coll. {s['collision_rate']:.0%}, t/o {s['timeout_rate']:.0%})"
            )
        lines.append(f"| {agent} | " + " | ".join(cells) + " |")
    return lines


def _verdicts_section(record: dict, found: list[dict]) -> list[str]:
    """The study in a sentence, each claim's verdict, and the claims."""
    proto = record["protocol"]
    lines = [
        "# excavator_jax study: the paper's claims, tested",
        "",
        f"{proto['seeds']} pipeline seeds (from {proto['first_seed']}), each with its own paper "
        f"split, {proto['train_episodes']} demonstrations ({proto['demonstrator']}), NUTS fit "
        f"and BC grid ({proto['bc_grid']}); every agent on the same {proto['heldout_episodes']} "
        f"held-out LHS episodes (eval seed {proto['eval_seed']}; the expert on the first "
        f"{proto['expert_episodes']}), under every decoding and mask variant.",
        "",
        "## Verdicts",
        "",
        "| claim | mask | verdict | evidence |",
        "| --- | --- | --- | --- |",
    ]
    for v in found:
        lines.append(f"| {v['claim']} | {v['mask']} | **{v['verdict']}** | {v['evidence']} |")
    lines += ["", "Claims:", ""]
    lines += [f"- `{name}`: {text}" for name, text in CLAIMS.items()]
    return lines


def _human_source_section(record: dict) -> list[str]:
    """The human-like operator's demonstrations and its agents' tables (none without it)."""
    proto = record["protocol"]
    source = record.get("human_source")
    if source is None:
        return []
    demos = [s["demos"] for s in source["seeds"]]
    lines = [
        "",
        "## The human-like operator as the data source",
        "",
        f"Demonstrations: {source['demonstrator']}, {demos[0]['episodes']} per seed; the "
        "operator succeeded in "
        + ", ".join(f"{d['success_rate']:.0%}" for d in demos)
        + " of them (per seed). Module sets: "
        + "; ".join(f"`{a}` = {', '.join(m)}" for a, m in source["module_sets"].items())
        + ". `human_bc` is BC (the configuration BC's grid chose on the expert's "
        "demonstrations) trained on the operator's; `human` is the operator itself "
        f"(sampled, the first {proto['expert_episodes']} episodes).",
    ]
    for decoding in proto["decodings"]:
        lines += [
            "",
            f"### Success rate, {decoding} decoding (mean ± SD over seeds)",
            "",
            *_table(record, decoding, "human_source"),
        ]
    return lines


def _efficiency_section(record: dict) -> list[str]:
    """IRL's and BC's success per number of demonstrations (none without a sweep)."""
    decodings = record["protocol"]["decodings"]
    eff = record["data_efficiency"]
    if not eff["demos"]:
        return []
    lines = [
        "",
        f"## Data efficiency ({eff['mask']} mask, seeds {eff['seeds']})",
        "",
        "| demonstrations | " + " | ".join(f"IRL {d} | BC {d}" for d in decodings) + " |",
        "| --- | " + " | ".join("--- | ---" for _ in decodings) + " |",
    ]
    for irl, bc in zip(eff["irl"], eff["bc"], strict=True):
        cells = []
        for d in decodings:
            cells += [f"{irl[d]['mean']:.0%}", f"{bc[d]['mean']:.0%}"]
        lines.append(f"| {irl['n']} | " + " | ".join(cells) + " |")
    return lines


def _markdown(record: dict, found: list[dict]) -> str:
    """``study.md``: the verdicts, the success tables, the human source, the sweep, the figures
    and the timings."""
    lines = _verdicts_section(record, found)
    for decoding in record["protocol"]["decodings"]:
        lines += [
            "",
            f"## Success rate, {decoding} decoding (mean ± SD over seeds)",
            "",
            *_table(record, decoding),
        ]
    lines += _human_source_section(record)
    lines += _efficiency_section(record)
    lines += [
        "",
        "## Figures",
        "",
        "![success](fig_study_success.png)",
        "",
        "![data efficiency](fig_study_efficiency.png)",
        "",
        "![paired path lengths](fig_study_paths.png)",
        "",
        "## Timing (s)",
        "",
        "| stage | seconds |",
        "| --- | --- |",
        *[f"| {k} | {v} |" for k, v in record["timing_s"].items()],
        "",
    ]
    return "\n".join(lines)


def _figures(out_dir: str, record: dict) -> None:
    from matplotlib.figure import Figure

    proto = record["protocol"]
    agents = list(record["agents"])
    masks, decodings = proto["masks"], proto["decodings"]
    fig = Figure(figsize=(3.2 * len(masks), 3.6))
    axes = fig.subplots(1, len(masks), sharey=True, squeeze=False)[0]
    for ax, m in zip(axes, masks, strict=True):
        for j, d in enumerate(decodings):
            x = np.arange(len(agents)) + (j - 0.5) * 0.3
            for i, agent in enumerate(agents):
                s = record["agents"][agent][d][m]["success_rate"]
                ax.scatter(
                    np.full(len(s["per_seed"]), x[i]), s["per_seed"], s=8, color=f"C{j}", alpha=0.5
                )
                ax.scatter([x[i]], [s["mean"]], marker="_", s=120, color=f"C{j}")
            ax.scatter([], [], color=f"C{j}", label=d)
        ax.set_title(f"mask: {m}", fontsize=9)
        ax.set_xticks(np.arange(len(agents)), agents, rotation=70, fontsize=7)
        ax.set_ylim(-0.02, 1.02)
    axes[0].set_ylabel("success rate (per seed; bar: mean)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fileio.save_figure(fig, os.path.join(out_dir, "fig_study_success.png"), dpi=110)

    eff = record["data_efficiency"]
    fig = Figure(figsize=(4.5, 3.2))
    ax = fig.subplots()
    for j, d in enumerate(decodings):
        for family, style in (("irl", "-o"), ("bc", "--s")):
            ys = [row[d]["mean"] for row in eff[family]]
            ax.plot(eff["demos"], ys, style, color=f"C{j}", label=f"{family.upper()} {d}")
    ax.set_xlabel("demonstration episodes")
    ax.set_ylabel(f"success rate ({eff['mask']} mask)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fileio.save_figure(fig, os.path.join(out_dir, "fig_study_efficiency.png"), dpi=110)

    fig = Figure(figsize=(3.2 * len(masks), 3.0))
    axes = fig.subplots(1, len(masks), sharey=True, squeeze=False)[0]
    for ax, m in zip(axes, masks, strict=True):
        for j, d in enumerate(decodings):
            path = _pair(record, "irl", "bc", d, m)["joint_path_length_m"]
            if path["diff_ci95"] is None:
                continue
            diff = path["a"] - path["b"]
            lo, hi = path["diff_ci95"]
            ax.errorbar([j], [diff], yerr=[[diff - lo], [hi - diff]], fmt="o", color=f"C{j}")
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_xticks(range(len(decodings)), decodings)
        ax.set_title(f"mask: {m}", fontsize=9)
    axes[0].set_ylabel("IRL − BC path length, m\n(episodes both solve, 95 % CI)")
    fig.tight_layout()
    fileio.save_figure(fig, os.path.join(out_dir, "fig_study_paths.png"), dpi=110)


def write_report(out_dir: str, record: dict) -> list[dict]:
    """Write ``study.md`` and the figures into ``out_dir``; returns the verdicts."""
    found = verdicts(record)
    _figures(out_dir, record)
    with fileio.atomic_open(os.path.join(out_dir, "study.md"), "w") as f:
        f.write(_markdown(record, found))
    return found
