"""The words and figures of a study: ``study.md``, a verdict per claim of the paper, three plots.

Every number in the report comes from the ``study.json`` record (``study_record``). A claim
*holds* when its paired tests favour it under every decoding, *does not hold* when they go
against it under some decoding and for it under none, and is *inconclusive* otherwise (no
significant difference, or the decodings disagree). Each test compares the mean difference
between the two agents (success in points, or path length on the runs both solve) with its
spread over seeds and over episodes (``stats.seed_episode_difference``), and all the tests the
verdicts rest on are adjusted together by Holm's method at :data:`ALPHA`, so that the study as a
whole, not each of its dozens of tests, keeps that error rate.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from excavator_jax.core import fileio
from excavator_jax.core.stats import holm

__all__ = ["ALPHA", "CLAIMS", "adjust", "verdicts", "write_report"]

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
    "added set without that module (its ablation); for path_placement, the added set with it "
    "more often than without.",
    "path_agent": "Fitted to the human-like operator, the path agent (obstacle_avoidance and "
    "path_placement) succeeds more often than the added modules' agent.",
    "expert_path_agent": "Fitted to the expert, the path agent succeeds more often than the "
    "paper's two modules.",
    "dynamic_lookahead": "On the hydraulic machine, a lookahead through the machine's dynamics "
    "(irl_dynamic: fitted and acting with it) makes the IRL agent succeed more often than the "
    "kinematic lookahead (irl).",
}

_ABLATIONS = ("irl_prior", "irl_target_only", "irl_obstacle_only", "bc_features")

#: Where each kind of verdict test keeps its numbers in a ``paired`` entry.
_FIELDS = {"success": "success_diff", "path": "path_diff_m"}


class _Claim(NamedTuple):
    """One verdict: a claim under one mask, decided by the paired tests of ``pairs`` (``(a, b)``
    under each decoding; ``a`` is the side the claim favours), of one ``kind``."""

    claim: str
    mask: str
    pairs: tuple[tuple[str, str], ...]
    kind: str = "success"
    section: str = ""
    note: str = ""


def _entries(record: dict, section: str) -> list[dict]:
    if section == "data_efficiency":
        return record["data_efficiency"]["paired"]
    return (record[section] if section else record)["paired"]


def _find(record: dict, claim: _Claim, a: str, b: str, decoding: str) -> tuple[dict, bool]:
    """The recorded entry of ``a`` against ``b`` (or ``b`` against ``a``: then ``True``)."""
    for p in _entries(record, claim.section):
        if (p["decoding"], p["mask"]) != (decoding, claim.mask):
            continue
        if (p["a"], p["b"]) == (a, b):
            return p, False
        if (p["b"], p["a"]) == (a, b):
            return p, True
    raise KeyError((claim.section, a, b, decoding, claim.mask))


def _flipped(p: dict) -> dict:
    """``p`` seen from its ``b`` side: the counts swapped, the differences negated."""

    def negate(d):
        if d.get("mean") is None:
            return d
        return dict(d, mean=-d["mean"], ci95=[-d["ci95"][1], -d["ci95"][0]])

    path = dict(p["joint_path_length_m"], a=p["joint_path_length_m"]["b"])
    path["b"] = p["joint_path_length_m"]["a"]
    ci = p["joint_path_length_m"]["diff_ci95"]
    path["diff_ci95"] = None if ci is None else [-ci[1], -ci[0]]
    return dict(
        p,
        a=p["b"],
        b=p["a"],
        a_only=p["b_only"],
        b_only=p["a_only"],
        success_diff=negate(p["success_diff"]),
        path_diff_m=negate(p["path_diff_m"]),
        joint_path_length_m=path,
    )


def _pairs_of(record: dict, claim: _Claim) -> list[dict]:
    """Every test of ``claim``, each seen from the side the claim favours."""
    out = []
    for a, b in claim.pairs:
        for d in record["protocol"]["decodings"]:
            entry, flip = _find(record, claim, a, b, d)
            out.append(_flipped(entry) if flip else entry)
    return out


def _direction(p: dict, kind: str = "success") -> int:
    """+1: the claim's side is significantly better (more successes, shorter paths), -1: the
    other side is, 0: no significant difference, by the Holm-adjusted p."""
    test = p[_FIELDS[kind]]
    if test["mean"] is None or test["p_adjusted"] is None or test["p_adjusted"] >= ALPHA:
        return 0
    better = test["mean"] > 0 if kind == "success" else test["mean"] < 0
    return 1 if better else -1


def _combine(directions: list[int]) -> str:
    if directions and all(d > 0 for d in directions):
        return "holds"
    if any(d < 0 for d in directions) and not any(d > 0 for d in directions):
        return "does not hold"
    return "inconclusive"


def _evidence(p: dict, kind: str = "success") -> str:
    test = p[_FIELDS[kind]]
    unit = "points" if kind == "success" else "m"
    if test["mean"] is None:
        return f"{p['decoding']}: too few episodes to compare"
    lo, hi = test["ci95"]
    head = f"{p['decoding']}: {p['a']} − {p['b']} {test['mean']:+.1f} {unit} [{lo:+.1f}, {hi:+.1f}]"
    if kind == "path":
        head = (
            f"{p['decoding']}: {p['joint_path_length_m']['n']} runs both solve, {p['a']} − "
            f"{p['b']} {test['mean']:+.2f} m [{lo:+.2f}, {hi:+.2f}]"
        )
    return f"{head}, adjusted p = {test['p_adjusted']:.2g}"


def _claims(record: dict) -> list[_Claim]:
    """Every verdict a study record supports, in report order."""
    claims = []
    # Records of studies before the path agent have no irl_path.
    path_agent = any("irl_path" in (p["a"], p["b"]) for p in record["paired"])
    # Studies on the hydraulic machine have irl_dynamic.
    dynamic = any("irl_dynamic" in (p["a"], p["b"]) for p in record["paired"])
    for mask in record["protocol"]["masks"]:
        claims.append(_Claim("success", mask, (("irl", "bc"),)))
        claims.append(_Claim("path_length", mask, (("irl", "bc"),), kind="path"))
        claims.append(_Claim("learned_reward", mask, tuple(("irl", b) for b in _ABLATIONS)))
        if path_agent:
            claims.append(_Claim("expert_path_agent", mask, (("irl_path", "irl"),)))
        if dynamic:
            claims.append(_Claim("dynamic_lookahead", mask, (("irl_dynamic", "irl"),)))
    claims += _human_claims(record)
    eff = record["data_efficiency"]
    if eff["demos"]:
        n = eff["demos"][0]
        note = f"{n} demonstrations, seeds {eff['seeds']}: "
        pair = ((f"irl@{n}", f"bc@{n}"),)
        claims.append(
            _Claim("data_efficiency", eff["mask"], pair, section="data_efficiency", note=note)
        )
    return claims


def _human_claims(record: dict) -> list[_Claim]:
    """The human source's claims, per mask it was evaluated under (none without it)."""
    source = record.get("human_source")
    if source is None:
        return []
    claims = []
    for mask in source["masks"]:
        claims.append(
            _Claim("human_success", mask, (("human_irl", "human_bc"),), section="human_source")
        )
        note = _bar_note(source["bar"], mask)
        added = (("human_irl_added", "human_irl"),)
        claims.append(_Claim("added_modules", mask, added, section="human_source", note=note))
        for agent in source["module_sets"]:
            if agent.startswith("human_irl_added-"):
                module = agent.removeprefix("human_irl_added-")
                pair = (("human_irl_added", agent),)
                claims.append(_Claim(f"module:{module}", mask, pair, section="human_source"))
            elif agent.startswith("human_irl_added+"):
                module = agent.removeprefix("human_irl_added+")
                pair = ((agent, "human_irl_added"),)
                claims.append(_Claim(f"module:{module}", mask, pair, section="human_source"))
        if "human_irl_path" in source["module_sets"]:
            path_bar = source.get("path_bar", {"met": None})
            note = _bar_note(path_bar, mask)
            pair = (("human_irl_path", "human_irl_added"),)
            claims.append(_Claim("path_agent", mask, pair, section="human_source", note=note))
    return claims


def _bar_note(bar: dict, mask: str) -> str:
    """A verdict's note on a target judged under ``mask``; empty where it was not."""
    if bar["met"] is None or bar["mask"] != mask:
        return ""
    return (
        f"; target ({bar['decoding']}: success ≥ {bar['success_at_least']:.0%}, "
        f"collisions ≤ {bar['collisions_at_most']:.0%}): "
        f"{'met' if bar['met'] else 'missed'}, {bar['success']:.1%} success, "
        f"{bar['collisions']:.1%} collisions"
    )


def adjust(record: dict) -> list[_Claim]:
    """Holm's adjustment over every test the verdicts rest on, written into the record's
    ``paired`` entries (``p_adjusted``; None where an entry is no verdict's test); the claims."""
    claims = _claims(record)
    tests = {}
    for claim in claims:
        for a, b in claim.pairs:
            for d in record["protocol"]["decodings"]:
                entry, _ = _find(record, claim, a, b, d)
                tests[(id(entry), claim.kind)] = entry[_FIELDS[claim.kind]]
    raw = [1.0 if t["p"] is None else t["p"] for t in tests.values()]
    for test, adjusted in zip(tests.values(), holm(raw), strict=True):
        test["p_adjusted"] = float(adjusted)
    return claims


def verdicts(record: dict) -> list[dict]:
    """One verdict per claim and mask variant: ``{"claim", "mask", "verdict", "evidence"}``.

    The record's tests are adjusted first (:func:`adjust`)."""
    out = []
    for claim in adjust(record):
        pairs = _pairs_of(record, claim)
        several = len(claim.pairs) > 1
        evidence = "; ".join(
            (f"vs {p['b']} ({_evidence(p, claim.kind)})" if several else _evidence(p, claim.kind))
            for p in pairs
        )
        out.append(
            {
                "claim": claim.claim,
                "mask": claim.mask,
                "verdict": _combine([_direction(p, claim.kind) for p in pairs]),
                "evidence": claim.note + evidence
                if claim.claim == "data_efficiency"
                else evidence + claim.note,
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
        f"{proto['expert_episodes']}), under every decoding and mask variant, on the "
        f"{proto.get('dynamics', 'servo')} machine.",
        "",
        "## Verdicts",
        "",
        "A claim holds when, under both decodings, the agent it favours does better than the "
        "other by more than the seeds' and the episodes' own scatter explains (each difference "
        "is shown with its 95 % interval). Because the study tests dozens of claims at once, "
        "the chances are corrected for their number (Holm's method), so that the study as a "
        f"whole calls a difference by chance at most {ALPHA:.0%} of the time.",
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
        claim = _Claim("path_length", m, (("irl", "bc"),), kind="path")
        for j, p in enumerate(_pairs_of(record, claim)):
            test = p["path_diff_m"]
            if test["mean"] is None:
                continue
            diff, (lo, hi) = test["mean"], test["ci95"]
            ax.errorbar([j], [diff], yerr=[[diff - lo], [hi - diff]], fmt="o", color=f"C{j}")
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_xticks(range(len(decodings)), decodings)
        ax.set_title(f"mask: {m}", fontsize=9)
    axes[0].set_ylabel("IRL − BC path length, m\n(runs both solve, 95 % CI)")
    fig.tight_layout()
    fileio.save_figure(fig, os.path.join(out_dir, "fig_study_paths.png"), dpi=110)


def write_report(out_dir: str, record: dict) -> list[dict]:
    """Write ``study.md`` and the figures into ``out_dir``; returns the verdicts."""
    found = verdicts(record)
    _figures(out_dir, record)
    with fileio.atomic_open(os.path.join(out_dir, "study.md"), "w") as f:
        f.write(_markdown(record, found))
    return found
