"""``excavator-jax study --quick`` end to end: the contract, resume, a number reproduced by
``evaluate``, and the statistics and verdicts behind the report."""

import json
import os

import numpy as np
import pytest

from excavator_jax.apps.cli import main
from excavator_jax.core import stats
from excavator_jax.sim.config import MASKS
from excavator_jax.studies.study import report as study_report
from excavator_jax.studies.study.record import (
    ADDED_MODULES,
    AGENTS,
    HUMAN_AGENTS,
    HUMAN_MODULE_SETS,
)

TOP_KEYS = {
    "protocol",
    "seeds",
    "agents",
    "paired",
    "data_efficiency",
    "timing_s",
    "versions",
    "verdicts",
    "human_source",
}

#: The verdicts' claims: one ``module:<name>`` per added module.
CLAIM_NAMES = {c for c in study_report.CLAIMS if c != "module:<name>"} | {
    f"module:{m}" for m in ADDED_MODULES
}


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory, pool_programs):
    out = str(tmp_path_factory.mktemp("study") / "s")
    with pool_programs() as programs:
        assert main(["study", "--quick", "--out", out]) == 0
    # Every agent, the demonstrations included, ran on one compiled pool program.
    assert len(programs) == 1
    with open(os.path.join(out, "study.json")) as f:
        return out, json.load(f)


def test_quick_study_writes_the_whole_contract(quick_study):
    out, record = quick_study
    assert set(record) == TOP_KEYS
    assert record["protocol"]["eval_seed"] == 10_000 and record["protocol"]["seeds"] == 2
    assert len(record["seeds"]) == 2
    assert set(record["agents"]) == set(AGENTS)
    for agent, by_decoding in record["agents"].items():
        assert set(by_decoding) == {"greedy", "sample"}
        for by_mask in by_decoding.values():
            assert set(by_mask) == set(MASKS)
            for entry in by_mask.values():
                assert set(entry) >= {
                    "success_rate",
                    "collision_rate",
                    "timeout_rate",
                    "path_length_m",
                }
                assert set(entry["success_rate"]) == {"mean", "sd", "per_seed"}
                assert len(entry["success_rate"]["per_seed"]) == (1 if agent == "expert" else 2)
    pairs = len(AGENTS) * (len(AGENTS) - 1) // 2
    assert len(record["paired"]) == pairs * 2 * len(MASKS)
    for p in record["paired"]:
        assert set(p) >= {"a", "b", "decoding", "mask", "mcnemar_p", "a_only", "b_only"}
        assert set(p["joint_path_length_m"]) >= {"a", "b", "diff_ci95"}
        assert 0.0 <= p["mcnemar_p"] <= 1.0
    eff = record["data_efficiency"]
    assert eff["demos"] == [4, 8] and len(eff["irl"]) == len(eff["bc"]) == 2
    for name in ("study.md", "heldout.npz", "fig_study_success.png", "fig_study_efficiency.png"):
        assert os.path.exists(os.path.join(out, name)), name
    for k in (0, 1):
        assert os.path.exists(os.path.join(out, "seeds", str(k), "fit.json"))
        assert os.path.exists(os.path.join(out, "seeds", str(k), "bc", "config.json"))
    claims = {v["claim"] for v in record["verdicts"]}
    assert claims == CLAIM_NAMES
    assert all(
        v["verdict"] in ("holds", "does not hold", "inconclusive") for v in record["verdicts"]
    )
    text = open(os.path.join(out, "study.md")).read()
    assert "## Verdicts" in text and "irl_target_only" in text


def test_the_human_source_is_in_the_study(quick_study):
    out, record = quick_study
    source = record["human_source"]
    assert source["masks"] == ["no_obstacles"]
    assert set(source["agents"]) == set(HUMAN_AGENTS)
    assert source["module_sets"]["human_irl"] == ["obstacle_avoidance", "targeted_placement"]
    for agent in HUMAN_AGENTS[:-1]:
        for d in ("greedy", "sample"):
            rates = source["agents"][agent][d]["no_obstacles"]["success_rate"]["per_seed"]
            assert len(rates) == 2 and all(0.0 <= r <= 1.0 for r in rates)
    assert set(source["agents"]["human"]) == {"sample"}
    for k, seed in enumerate(source["seeds"]):
        assert seed["demos"]["episodes"] == 8  # the quick study's train_episodes
        assert set(seed["fits"]) == set(HUMAN_MODULE_SETS)
        for agent, names in HUMAN_MODULE_SETS.items():
            fit = json.load(open(f"{out}/seeds/{k}/human/fit_{agent[6:]}.json"))
            assert [m["name"] for m in fit["modules"]] == list(names)
            assert len(fit["params"]["r"]) == len(names)
    bar = source["bar"]
    assert bar["agent"] == "human_irl_added" and isinstance(bar["met"], bool)
    assert (
        bar["success"]
        == (source["agents"]["human_irl_added"]["greedy"]["no_obstacles"]["success_rate"]["mean"])
    )
    pairs = {(p["a"], p["b"], p["decoding"]) for p in source["paired"]}
    for m in ADDED_MODULES:
        assert ("human_irl_added", f"human_irl_added-{m}", "greedy") in pairs
    assert ("human_irl", "irl", "sample") in pairs
    text = open(os.path.join(out, "study.md")).read()
    assert "## The human-like operator as the data source" in text
    assert "human_irl_added-body" in text


def _evaluate_greedy_no_obstacles(fit: str, out: str, record: dict, tmp_path) -> dict:
    """``excavator-jax evaluate`` of ``irl:FIT`` on the study's held-out set, greedy, under the
    no_obstacles mask, with the study's eval seed: its summary."""
    e = str(tmp_path / "e.json")
    argv = ["evaluate", "--policy", f"irl:{fit}", "--scenarios", f"{out}/heldout.npz"]
    argv += ["--out", e, "--seed", str(record["protocol"]["eval_seed"])]
    argv += ["--decoding", "greedy", "--mask", "no_obstacles"]
    assert main(argv) == 0
    summary = json.loads(open(e).read())
    assert summary["decoding"] == "greedy" and summary["mask"] == "no_obstacles"
    return summary


def test_an_ablated_module_set_is_what_evaluate_gives(quick_study, tmp_path):
    """The study runs ``human_irl_added-body`` as the full module set with body's weight 0;
    ``evaluate`` runs its own 4-module agent: the same episodes' outcomes."""
    out, record = quick_study
    fit = f"{out}/seeds/0/human/fit_irl_added-body.json"
    summary = _evaluate_greedy_no_obstacles(fit, out, record, tmp_path)
    entry = record["human_source"]["agents"]["human_irl_added-body"]["greedy"]["no_obstacles"]
    assert summary["success_rate"] == entry["success_rate"]["per_seed"][0]


def test_a_per_seed_number_is_what_evaluate_gives(quick_study, tmp_path):
    """The fitted IRL agent of seed 1, greedy, under the no_obstacles mask."""
    out, record = quick_study
    summary = _evaluate_greedy_no_obstacles(f"{out}/seeds/1/fit.json", out, record, tmp_path)
    study_rate = record["agents"]["irl"]["greedy"]["no_obstacles"]["success_rate"]["per_seed"][1]
    assert summary["success_rate"] == study_rate


def test_a_rerun_resumes_from_the_finished_stages(quick_study):
    out, record = quick_study
    kept = [os.path.join("seeds", "0", "fit.json"), os.path.join("stages", "eval_irl.npz")]
    kept.append(os.path.join("stages", "eval_human_irl.npz"))
    before = [os.path.getmtime(os.path.join(out, name)) for name in kept]
    assert main(["study", "--quick", "--out", out]) == 0
    with open(os.path.join(out, "study.json")) as f:
        again = json.load(f)
    assert [os.path.getmtime(os.path.join(out, name)) for name in kept] == before
    assert again["agents"] == record["agents"] and again["paired"] == record["paired"]


def test_no_human_leaves_the_human_source_out(tmp_path, monkeypatch):
    from excavator_jax.studies.study import protocol as study

    seen = {}

    def run_study(out, **kwargs):
        seen.update(kwargs)
        return {"verdicts": [], "protocol": {"seeds": 1}, "timing_s": {"this_run": 0.0}}

    monkeypatch.setattr(study, "run_study", run_study)
    assert main(["study", "--quick", "--out", str(tmp_path / "a"), "--no-human"]) == 0
    assert seen["human"] is False
    assert main(["study", "--quick", "--out", str(tmp_path / "b")]) == 0
    assert seen["human"] is True


def test_bad_study_arguments_exit_2(tmp_path, capsys):
    assert main(["study", "--quick", "--out", str(tmp_path / "s"), "--mask", "oracle,x"]) == 2
    assert "mask" in capsys.readouterr().err
    assert main(["study", "--seeds", "0", "--out", str(tmp_path / "s")]) == 2
    assert not os.path.exists(tmp_path / "s" / "study.json")


def test_mcnemar_and_bootstrap():
    assert stats.mcnemar_exact(0, 0) == 1.0
    assert stats.mcnemar_exact(5, 0) == pytest.approx(2 * 0.5**5)
    assert stats.mcnemar_exact(3, 3) == 1.0
    assert stats.mcnemar_exact(1, 9) == pytest.approx(stats.mcnemar_exact(9, 1))
    x = np.arange(20.0)
    lo, hi = stats.bootstrap_mean_ci(x, seed=1)
    assert lo < x.mean() < hi and stats.bootstrap_mean_ci(x, seed=1) == [lo, hi]
    assert stats.bootstrap_mean_ci(np.array([])) is None


def _record(a_only, b_only, p, diff_ci):
    pair = lambda a, b, d: {
        "a": a,
        "b": b,
        "decoding": d,
        "mask": "oracle",
        "mcnemar_p": p[d],
        "a_only": a_only[d],
        "b_only": b_only[d],
        "joint_path_length_m": {"n": 10, "a": 14.0, "b": 15.0, "diff_ci95": diff_ci},
    }
    others = ("bc", "irl_prior", "irl_target_only", "irl_obstacle_only", "bc_features")
    return {
        "protocol": {"decodings": ["greedy", "sample"], "masks": ["oracle"]},
        "paired": [pair("irl", b, d) for b in others for d in ("greedy", "sample")],
        "data_efficiency": {"demos": []},
    }


def test_verdicts_follow_the_paired_tests():
    both = {"greedy": 0.001, "sample": 0.001}
    win = _record({"greedy": 30, "sample": 20}, {"greedy": 5, "sample": 2}, both, [-2.0, -0.5])
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(win)}
    assert found == {"success": "holds", "path_length": "holds", "learned_reward": "holds"}
    lose = _record({"greedy": 2, "sample": 3}, {"greedy": 30, "sample": 9}, both, [0.5, 2.0])
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(lose)}
    assert found["success"] == "does not hold" and found["path_length"] == "does not hold"
    mixed = _record({"greedy": 30, "sample": 2}, {"greedy": 5, "sample": 30}, both, [-1.0, 1.0])
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(mixed)}
    assert found["success"] == "inconclusive" and found["path_length"] == "inconclusive"
    weak = _record(
        {"greedy": 30, "sample": 20},
        {"greedy": 5, "sample": 2},
        {"greedy": 0.2, "sample": 0.001},
        None,
    )
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(weak)}
    assert found["success"] == "inconclusive"


def test_the_human_source_verdicts_follow_its_paired_tests():
    pair = lambda a, b, d, a_only, b_only: {
        "a": a,
        "b": b,
        "decoding": d,
        "mask": "no_obstacles",
        "mcnemar_p": 0.001 if abs(a_only - b_only) > 10 else 0.5,
        "a_only": a_only,
        "b_only": b_only,
        "joint_path_length_m": {"n": 0, "a": None, "b": None, "diff_ci95": None},
    }
    paired = []
    for d in ("greedy", "sample"):
        paired.append(pair("human_irl", "human_bc", d, 40, 5))
        # Recorded the other way round: the verdict must flip it.
        paired.append(pair("human_irl", "human_irl_added", d, 3, 30))
        paired.append(pair("human_irl_added", "human_irl_added-body", d, 12, 11))
        paired.append(pair("human_irl_added", "human_irl_added-progress", d, 2, 30))
    record = {
        "protocol": {"decodings": ["greedy", "sample"], "masks": []},
        "paired": [],
        "data_efficiency": {"demos": []},
        "human_source": {
            "masks": ["no_obstacles"],
            "module_sets": {a: [] for a in HUMAN_MODULE_SETS if "body" in a or "progress" in a},
            "paired": paired,
            "bar": {"met": None, "mask": "no_obstacles"},
        },
    }
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(record)}
    assert found == {
        "human_success": "holds",
        "added_modules": "holds",
        "module:body": "inconclusive",
        "module:progress": "does not hold",
    }


def test_the_human_source_bar_names_its_target_in_words():
    """``bar.target`` says the target in words, from the same constants ``met`` is judged by."""
    from types import SimpleNamespace

    from excavator_jax.studies.study.record import BAR, bar_target, human_source_record

    config = SimpleNamespace(seeds=2, expert_episodes=3, styles=3, human_masks=("no_obstacles",))
    rng = np.random.default_rng(0)

    def run(n=6):
        success = rng.random(n) < 0.5
        return {
            "success": success,
            "collided": ~success & (rng.random(n) < 0.5),
            "timed_out": np.zeros(n, bool),
            "path_length": rng.uniform(10.0, 20.0, n),
        }

    agents = (*HUMAN_AGENTS[:-1], "irl", "bc")
    outcomes = {
        (agent, d, k, "no_obstacles"): run()
        for agent in agents
        for d in ("greedy", "sample")
        for k in range(config.seeds)
    }
    outcomes[("human", "sample", 0, "no_obstacles")] = run()
    fit = {"params": {}, "diagnostics": {}}
    pipelines = [
        {"human": {"demos": {}, "fits": dict.fromkeys(HUMAN_MODULE_SETS, fit)}}
        for _ in range(config.seeds)
    ]
    bar = human_source_record(config, 0, pipelines, outcomes)["bar"]
    assert set(bar) == {*BAR, "target", "met", "success", "collisions"}
    assert bar["target"] == bar_target(BAR)
    for words in ("human_irl_added", "greedy under no_obstacles", "at least 95%", "at most 1%"):
        assert words in bar["target"]
    greedy = [outcomes[("human_irl_added", "greedy", k, "no_obstacles")] for k in range(2)]
    assert bar["success"] == pytest.approx(np.mean([np.mean(r["success"]) for r in greedy]))
    assert bar["met"] is (bar["success"] >= 0.95 and bar["collisions"] <= 0.01)
    shifted = dict(BAR, success_at_least=0.5, collisions_at_most=0.2)
    assert "at least 50%" in bar_target(shifted) and "at most 20%" in bar_target(shifted)
