"""``excavator-jax study --quick`` end to end: the contract, resume, a number reproduced by
``evaluate``, and the statistics and verdicts behind the report."""

import dataclasses
import json
import os

import jax
import launch
import numpy as np
import pytest
import scipy.stats

from excavator_jax.apps.cli import main
from excavator_jax.core import stats
from excavator_jax.sim.config import MASKS
from excavator_jax.studies.study import protocol as study_protocol
from excavator_jax.studies.study import record as study_record
from excavator_jax.studies.study import report as study_report
from excavator_jax.studies.study.record import (
    ADDED_MODULES,
    AGENTS,
    HUMAN_AGENTS,
    HUMAN_MODULE_SETS,
    PATH_MODULES,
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
    "compile",
    "processes",
    "devices",
}

#: The verdicts' claims of a servo study: one ``module:<name>`` per added module and the path
#: module (``dynamic_lookahead`` is the hydraulic machine's).
CLAIM_NAMES = {c for c in study_report.CLAIMS if c not in ("module:<name>", "dynamic_lookahead")}
CLAIM_NAMES |= {f"module:{m}" for m in (*ADDED_MODULES, "path_placement")}


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory, pool_programs):
    out = str(tmp_path_factory.mktemp("study") / "s")
    with pool_programs() as programs:
        assert main(["study", "--quick", "--out", out]) == 0
    # Every agent, the demonstrations included, ran on one compiled pool program.
    assert len(programs) == 1
    with open(os.path.join(out, "study.json")) as f:
        return out, json.load(f)


@pytest.mark.slow
def test_a_quick_study_over_two_processes_equals_one_process(quick_study, tmp_path):
    out, one = quick_study
    runs = launch.run(["study", "--quick", "--out", "s"], 2, tmp_path)
    for rc, _, err in runs:
        assert rc == 0, err
    assert "process 0 writes s" in runs[1][1]
    with open(tmp_path / "s" / "study.json") as f:
        two = json.load(f)
    assert (one["processes"], two["processes"]) == (1, 2)
    assert launch.without_run_facts(two) == launch.without_run_facts(one)
    assert set(two["timing_s"]) == set(one["timing_s"])  # each seed's time, from its process
    with np.load(os.path.join(out, "episodes.npz")) as a, np.load(tmp_path / "s/episodes.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.slow
def test_quick_study_writes_the_whole_contract(quick_study):
    out, record = quick_study
    assert set(record) == TOP_KEYS
    assert record["compile"]["programs"] > 0 and record["compile"]["trace_lower_s"] > 0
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
    inference = record["protocol"]["inference"]
    assert set(inference) >= {"resampling", "resamples", "multiplicity"}
    assert inference["multiplicity"] == "holm"
    adjusted = 0
    for p in record["paired"]:
        assert set(p) >= {"a", "b", "decoding", "mask", "mcnemar_p", "a_only", "b_only"}
        assert set(p["joint_path_length_m"]) >= {"a", "b", "diff_ci95"}
        assert 0.0 <= p["mcnemar_p"] <= 1.0
        assert set(p["success_diff"]) >= {"mean", "ci95", "p", "p_adjusted"}
        assert set(p["path_diff_m"]) >= {"mean", "ci95"}
        if "expert" not in (p["a"], p["b"]):  # the expert played fewer episodes
            by = record["agents"]
            rates = [by[p[x]][p["decoding"]][p["mask"]]["success_rate"] for x in "ab"]
            expected = 100 * (rates[0]["mean"] - rates[1]["mean"])
            assert p["success_diff"]["mean"] == pytest.approx(expected)
        if p["success_diff"]["p_adjusted"] is not None:
            adjusted += 1
            assert p["success_diff"]["p_adjusted"] >= p["success_diff"]["p"]
    assert adjusted > 0  # the verdicts' tests (irl against BC and its ablations) are adjusted
    eff = record["data_efficiency"]
    assert eff["demos"] == [4, 8] and len(eff["irl"]) == len(eff["bc"]) == 2
    for name in ("study.md", "heldout.npz", "fig_study_success.png", "fig_study_efficiency.png"):
        assert os.path.exists(os.path.join(out, name)), name
    for k in (0, 1):
        assert os.path.exists(os.path.join(out, "seeds", str(k), "fit.json"))
        path_fit = json.load(open(os.path.join(out, "seeds", str(k), "fit_path.json")))
        assert [m["name"] for m in path_fit["modules"]] == list(PATH_MODULES)
        assert record["seeds"][k]["path_fit"]["params"] == path_fit["params"]
        assert os.path.exists(os.path.join(out, "seeds", str(k), "bc", "config.json"))
    claims = {v["claim"] for v in record["verdicts"]}
    assert claims == CLAIM_NAMES
    assert all(
        v["verdict"] in ("holds", "does not hold", "inconclusive") for v in record["verdicts"]
    )
    text = open(os.path.join(out, "study.md")).read()
    assert "## Verdicts" in text and "irl_target_only" in text


@pytest.mark.slow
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
    path_bar = source["path_bar"]
    assert path_bar["agent"] == "human_irl_path" and isinstance(path_bar["met"], bool)
    assert path_bar["success_at_least"] == 0.97 and path_bar["collisions_at_most"] == 0.01
    entry = source["agents"]["human_irl_path"]["greedy"]["no_obstacles"]
    assert path_bar["success"] == entry["success_rate"]["mean"]
    pairs = {(p["a"], p["b"], p["decoding"]) for p in source["paired"]}
    for m in ADDED_MODULES:
        assert ("human_irl_added", f"human_irl_added-{m}", "greedy") in pairs
    assert ("human_irl", "irl", "sample") in pairs
    assert ("human_irl_path", "irl_path", "greedy") in pairs
    assert ("human_irl_added", "human_irl_path", "greedy") in pairs
    found = {(v["claim"], v["mask"]): v for v in record["verdicts"]}
    assert "target (greedy: success ≥ 97%" in found[("path_agent", "no_obstacles")]["evidence"]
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


@pytest.mark.slow
def test_an_ablated_module_set_is_what_evaluate_gives(quick_study, tmp_path):
    """The study runs ``human_irl_added-body`` as the full module set with body's weight 0;
    ``evaluate`` runs its own 4-module agent: the same episodes' outcomes."""
    out, record = quick_study
    fit = f"{out}/seeds/0/human/fit_irl_added-body.json"
    summary = _evaluate_greedy_no_obstacles(fit, out, record, tmp_path)
    entry = record["human_source"]["agents"]["human_irl_added-body"]["greedy"]["no_obstacles"]
    assert summary["success_rate"] == entry["success_rate"]["per_seed"][0]


@pytest.mark.slow
def test_the_path_agent_is_what_evaluate_gives(quick_study, tmp_path):
    """The study runs ``irl_path`` in the expert source's program of three modules
    (``EXPERT_FULL_SET``, ``targeted_placement`` at weight 0); ``evaluate`` runs the fit's own
    two: the same episodes' outcomes."""
    out, record = quick_study
    summary = _evaluate_greedy_no_obstacles(f"{out}/seeds/0/fit_path.json", out, record, tmp_path)
    entry = record["agents"]["irl_path"]["greedy"]["no_obstacles"]
    assert summary["success_rate"] == entry["success_rate"]["per_seed"][0]


@pytest.mark.slow
def test_a_per_seed_number_is_what_evaluate_gives(quick_study, tmp_path):
    """The fitted IRL agent of seed 1, greedy, under the no_obstacles mask."""
    out, record = quick_study
    summary = _evaluate_greedy_no_obstacles(f"{out}/seeds/1/fit.json", out, record, tmp_path)
    study_rate = record["agents"]["irl"]["greedy"]["no_obstacles"]["success_rate"]["per_seed"][1]
    assert summary["success_rate"] == study_rate


@pytest.mark.slow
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


def test_a_study_folder_of_other_agents_starts_afresh(tmp_path):
    """A folder whose stages were stamped without this library's agents (a study from before
    the path agents) keeps none of its finished stages: their outcomes lack the new agents."""
    from excavator_jax.studies.study import protocol as study

    config, masks = study._resolved_config(True, None, None, None, True)
    out = str(tmp_path / "s")
    os.makedirs(os.path.join(out, "stages"))
    old = {"seed": 0, "masks": list(masks), "config": dataclasses.asdict(config)}
    with open(os.path.join(out, "stages", "args.json"), "w") as f:
        json.dump(old, f)
    with open(os.path.join(out, "stages", "eval_irl.npz"), "w") as f:
        f.write("an earlier study's outcomes")
    started = study._start_study(out, config, masks, 0, progress=False)
    started.bar.close()
    assert not os.path.exists(os.path.join(out, "stages", "eval_irl.npz"))
    stamp = json.load(open(os.path.join(out, "stages", "args.json")))
    assert "irl_path" in stamp["agents"]["expert_source"]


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


def _runs(rng, success: float, seeds: int = 5, episodes: int = 200, path: float = 15.0):
    """``seeds`` runs of one agent on the same episodes, each episode solved with probability
    ``success`` in ``path`` metres (give or take a metre)."""
    return [
        {
            "success": rng.random(episodes) < success,
            "path_length": path + rng.normal(0.0, 1.0, episodes),
        }
        for _ in range(seeds)
    ]


def _pairs(rng, a, b, rates: dict, paths=(15.0, 15.0), mask="oracle") -> list[dict]:
    """``a`` against ``b`` under both decodings, recorded as ``study_record`` records them, with
    success rates ``rates[decoding] = (rate_a, rate_b)``."""
    return [
        study_record._paired(
            a,
            b,
            d,
            mask,
            _runs(rng, rates[d][0], path=paths[0]),
            _runs(rng, rates[d][1], path=paths[1]),
            seed=0,
        )
        for d in ("greedy", "sample")
    ]


def _record(rates: dict, paths=(15.0, 15.0), seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    others = ("bc", "irl_prior", "irl_target_only", "irl_obstacle_only", "bc_features")
    return {
        "protocol": {"decodings": ["greedy", "sample"], "masks": ["oracle"]},
        "paired": [p for b in others for p in _pairs(rng, "irl", b, rates, paths)]
        + _pairs(rng, "irl_path", "irl", rates, paths),
        "data_efficiency": {"demos": []},
    }


def test_verdicts_follow_the_paired_tests():
    win = _record({"greedy": (0.9, 0.4), "sample": (0.8, 0.5)}, paths=(13.0, 15.0))
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(win)}
    assert found == {
        "success": "holds",
        "path_length": "holds",
        "learned_reward": "holds",
        "expert_path_agent": "holds",
    }
    lose = _record({"greedy": (0.3, 0.9), "sample": (0.4, 0.7)}, paths=(17.0, 15.0))
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(lose)}
    assert found["success"] == "does not hold" and found["path_length"] == "does not hold"
    mixed = _record({"greedy": (0.9, 0.4), "sample": (0.4, 0.9)})
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(mixed)}
    assert found["success"] == "inconclusive" and found["path_length"] == "inconclusive"
    weak = _record({"greedy": (0.52, 0.5), "sample": (0.9, 0.4)})
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(weak)}
    assert found["success"] == "inconclusive"
    # Every test a verdict rests on is adjusted (Holm: at least its raw p), the rest are not.
    tests = [p["success_diff"] for p in weak["paired"]]
    assert all(t["p_adjusted"] >= t["p"] for t in tests)


def test_the_dynamic_lookahead_verdict_follows_its_paired_test():
    """A record with ``irl_dynamic`` (a study on the hydraulic machine) gains the verdict "a
    lookahead through the dynamics beats a kinematic one", decided by irl_dynamic against irl."""
    rates = {"greedy": (0.9, 0.4), "sample": (0.8, 0.5)}
    record = _record(rates)
    assert "dynamic_lookahead" not in {v["claim"] for v in study_report.verdicts(record)}
    for claimed, expected in (((0.9, 0.4), "holds"), ((0.3, 0.9), "does not hold")):
        record = _record(rates)
        rng = np.random.default_rng(2)
        both = {"greedy": claimed, "sample": claimed}
        record["paired"] += _pairs(rng, "irl_dynamic", "irl", both)
        found = {v["claim"]: v for v in study_report.verdicts(record)}
        assert found["dynamic_lookahead"]["verdict"] == expected
        assert found["dynamic_lookahead"]["mask"] == "oracle"
        assert found["success"]["verdict"] == "holds"  # irl against bc, as before


def test_a_hydraulic_study_record_has_the_dynamic_agent():
    """``study_record`` on the hydraulic machine: ``irl_dynamic`` among the agents, paired with
    every other, its fit in each seed's entry and ``protocol.dynamics``; a servo record as
    before."""
    rng = np.random.default_rng(3)
    config = dataclasses.replace(
        study_protocol.StudyConfig.quick(), human=False, efficiency_demos=(), expert_episodes=6
    )
    masks = ("oracle",)
    outcomes = {}
    for agent in study_record.study_agents("hydraulic"):
        for d in ("greedy", "sample"):
            for k in range(config.seeds):
                outcomes[(agent, d, k, "oracle")] = {
                    "success": rng.random(config.episodes) < 0.5,
                    "collided": np.zeros(config.episodes, bool),
                    "timed_out": np.zeros(config.episodes, bool),
                    "path_length": rng.uniform(10, 20, config.episodes),
                }
    fit = {"params": {}, "posterior": {}, "diagnostics": {}}
    pipelines = [
        {"folder": "s", "fit": fit, "path_fit": fit, "efficiency": {}} for _ in range(config.seeds)
    ]
    args = (config, masks, 0, 10_000, pipelines, outcomes)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(study_record.fileio, "read_json", lambda *_: {"best": {}})
        servo = study_record.study_record(*args)
        for p in pipelines:
            p["dynamic_fit"] = dict(fit, params={"eta": 0.5})
        hydraulic = study_record.study_record(*args, dynamics="hydraulic")
    assert servo["protocol"]["dynamics"] == "servo" and set(servo["agents"]) == set(AGENTS)
    assert "dynamic_fit" not in servo["seeds"][0]
    assert hydraulic["protocol"]["dynamics"] == "hydraulic"
    assert list(hydraulic["agents"]) == list(study_record.study_agents("hydraulic"))
    assert set(hydraulic["agents"]) == set(AGENTS) | {"irl_dynamic"}
    pairs = [(p["a"], p["b"]) for p in hydraulic["paired"] if "irl_dynamic" in (p["a"], p["b"])]
    assert {b if a == "irl_dynamic" else a for a, b in pairs} == set(AGENTS)
    assert len(pairs) == 2 * len(AGENTS)  # each pair under both decodings
    assert hydraulic["seeds"][1]["dynamic_fit"]["params"] == {"eta": 0.5}
    claims = {v["claim"] for v in study_report.verdicts(hydraulic)}
    assert "dynamic_lookahead" in claims and "success" in claims


def test_the_hydraulic_study_program_holds_the_dynamic_agent():
    """On the hydraulic machine the study's shared program has the dynamic-lookahead IRL agent
    as a member (the environment compiles once for it too), and its stamp names the agent."""
    from excavator_jax.agents import modular
    from excavator_jax.irl.modules import modules_by_name
    from excavator_jax.sim.config import EnvConfig
    from excavator_jax.sim.env import make_env
    from excavator_jax.studies.study import players
    from excavator_jax.studies.study.thetas import EXPERT_FULL_SET

    env = make_env(EnvConfig(dynamics="hydraulic"))
    config = dataclasses.replace(study_protocol.StudyConfig.quick(), human=False)
    shared = players.shared_program(env, config)
    full = modules_by_name(EXPERT_FULL_SET)
    theta = {"r": np.full(3, 1 / 3), "gamma": np.full(3, 0.9), "eta": 0.1}
    dynamic = modular.irl_policy(env, theta, full, lookahead_config=players.DYNAMIC_LOOKAHEAD)
    kinematic = modular.irl_policy(env, theta, full)
    assert shared.join(dynamic).act_fn is shared.act_fn
    assert shared.join(kinematic).act_fn is shared.act_fn
    assert shared.member(dynamic).weights[0] != shared.member(kinematic).weights[0]
    servo = players.shared_program(make_env(EnvConfig()), config)
    assert len(servo.templates) == len(shared.templates) - 1


def test_the_human_source_verdicts_follow_its_paired_tests():
    rng = np.random.default_rng(1)
    rates = lambda a, b: {"greedy": (a, b), "sample": (a, b)}
    mask = "no_obstacles"
    paired = [
        *_pairs(rng, "human_irl", "human_bc", rates(0.8, 0.3), mask=mask),
        # Recorded the other way round: the verdict must flip it.
        *_pairs(rng, "human_irl", "human_irl_added", rates(0.3, 0.8), mask=mask),
        *_pairs(rng, "human_irl_added", "human_irl_added-body", rates(0.6, 0.6), mask=mask),
        *_pairs(rng, "human_irl_added", "human_irl_added-progress", rates(0.3, 0.8), mask=mask),
        *_pairs(rng, "human_irl_added", "human_irl_path", rates(0.5, 0.95), mask=mask),
        *_pairs(
            rng, "human_irl_added", "human_irl_added+path_placement", rates(0.5, 0.9), mask=mask
        ),
    ]
    record = {
        "protocol": {"decodings": ["greedy", "sample"], "masks": []},
        "paired": [],
        "data_efficiency": {"demos": []},
        "human_source": {
            "masks": [mask],
            "module_sets": {
                a: []
                for a in HUMAN_MODULE_SETS
                if any(m in a for m in ("body", "progress", "path"))
            },
            "paired": paired,
            "bar": {"met": None, "mask": mask},
        },
    }
    found = {v["claim"]: v["verdict"] for v in study_report.verdicts(record)}
    assert found == {
        "human_success": "holds",
        "added_modules": "holds",
        "module:body": "inconclusive",
        "module:progress": "does not hold",
        "module:path_placement": "holds",
        "path_agent": "holds",
    }


def _study(rng, shift: float, seeds: int = 5, episodes: int = 200):
    """Two agents' successes ``(seeds, episodes)`` on shared episodes: each episode's difficulty
    is shared by both agents and every seed, each agent's seed adds its own effect (the
    pipeline's), and agent ``a`` is ``shift`` better on the logit scale."""
    difficulty = rng.normal(0.0, 1.5, episodes)
    out = []
    for mu in (0.5 + shift, 0.5):
        pipeline = rng.normal(0.0, 0.5, seeds)
        p = 1.0 / (1.0 + np.exp(-(mu + difficulty[None, :] + pipeline[:, None])))
        out.append(rng.random((seeds, episodes)) < p)
    return out


def test_equal_agents_hold_the_nominal_error_rate_where_pooled_mcnemar_does_not():
    """Over simulated studies of two equally good agents, the new test calls a difference in
    at most the nominal 5 %; McNemar's test pooled over seeds, which counts each episode once
    per seed, in far more."""
    rng = np.random.default_rng(0)
    new = pooled = 0
    studies = 300
    for _ in range(studies):
        a, b = _study(rng, 0.0)
        new += stats.seed_episode_difference(a.astype(float) - b).p < study_report.ALPHA
        pooled += stats.mcnemar_exact(int((a & ~b).sum()), int((b & ~a).sum())) < 0.05
    assert new / studies <= 0.05
    assert pooled / studies >= 0.3


def test_a_true_difference_is_still_found():
    rng = np.random.default_rng(1)
    found = [
        stats.seed_episode_difference(a.astype(float) - b).p < study_report.ALPHA
        for a, b in (_study(rng, 2.0) for _ in range(100))
    ]
    assert np.mean(found) >= 0.9


def test_the_seed_and_episode_difference_counts_both_sources():
    rng = np.random.default_rng(2)
    diff = rng.normal(0.0, 1.0, (5, 50))
    found = stats.seed_episode_difference(diff)
    expected = diff.mean(1).var(ddof=1) / 5 + diff.mean(0).var(ddof=1) / 50
    assert found.se == pytest.approx(np.sqrt(expected)) and found.df == 4
    assert found.ci95[0] < found.mean < found.ci95[1]
    one_seed = stats.seed_episode_difference(diff[:1])
    assert one_seed.df == 49 and one_seed.se == pytest.approx(diff[0].std(ddof=1) / np.sqrt(50))
    # With one seed it is SciPy's one-sample t-test over the episodes.
    scipy_test = scipy.stats.ttest_1samp(diff[0], 0.0)
    assert one_seed.p == pytest.approx(scipy_test.pvalue)
    np.testing.assert_allclose(one_seed.ci95, tuple(scipy_test.confidence_interval(0.95)))
    # Cells that do not count (runs one agent failed) drop out of every mean.
    valid = rng.random((5, 50)) < 0.5
    masked = stats.seed_episode_difference(np.where(valid, diff, 1e9), valid)
    assert masked.mean == pytest.approx(diff[valid].mean())
    assert stats.seed_episode_difference(diff[:, :1]) is None


def test_holm_adjusts_as_the_textbook_does():
    # Holm (1979): sorted p-values times (n, n-1, ...), made monotone, capped at 1.
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(stats.holm([0.5, 0.9]), [1.0, 1.0])
    assert stats.holm([]).size == 0


def test_the_human_source_bar_names_its_target_in_words():
    """``bar.target`` says the target in words, from the same constants ``met`` is judged by."""
    from types import SimpleNamespace

    from excavator_jax.studies.study.record import (
        BAR,
        PATH_BAR,
        bar_target,
        human_source_record,
    )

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

    agents = (*HUMAN_AGENTS[:-1], "irl", "irl_path", "bc")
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
    source = human_source_record(config, 0, pipelines, outcomes)
    bar = source["bar"]
    assert set(bar) == {*BAR, "target", "met", "success", "collisions"}
    assert bar["target"] == bar_target(BAR)
    for words in ("human_irl_added", "greedy under no_obstacles", "at least 95%", "at most 1%"):
        assert words in bar["target"]
    greedy = [outcomes[("human_irl_added", "greedy", k, "no_obstacles")] for k in range(2)]
    assert bar["success"] == pytest.approx(np.mean([np.mean(r["success"]) for r in greedy]))
    assert bar["met"] is (bar["success"] >= 0.95 and bar["collisions"] <= 0.01)
    path_bar = source["path_bar"]
    assert path_bar["target"] == bar_target(PATH_BAR)
    for words in ("human_irl_path", "obstacle_avoidance, path_placement", "at least 97%"):
        assert words in path_bar["target"]
    greedy = [outcomes[("human_irl_path", "greedy", k, "no_obstacles")] for k in range(2)]
    assert path_bar["success"] == pytest.approx(np.mean([np.mean(r["success"]) for r in greedy]))
    shifted = dict(BAR, success_at_least=0.5, collisions_at_most=0.2)
    assert "at least 50%" in bar_target(shifted) and "at most 20%" in bar_target(shifted)


# -- the study's parts, unit by unit ---------------------------------------------------------


def test_a_run_plan_lays_out_its_blocks_mask_major_and_splits_results_back():
    from excavator_jax.core.keys import episode_keys
    from excavator_jax.runs.evaluation import EpisodeResults
    from excavator_jax.studies.study.runs import Runs

    plan = Runs()
    theta = {"r": [[0.2, 0.8], [0.6, 0.4]], "gamma": [[0.9, 0.8], [0.7, 0.6]], "eta": [0.1, 0.2]}
    plan.add(("irl", "sample", 0), np.array([0, 1, 2]), ("oracle", "none"), theta)
    one = {"r": [1.0, 0.0], "gamma": [0.5, 0.5], "eta": 0.3}
    plan.add(("irl", "greedy", 1), np.array([4, 5]), ("oracle",), one, greedy=True)
    keys = episode_keys(7, 6)
    index, run_keys, masks = plan.layout(keys)
    np.testing.assert_array_equal(index, [0, 1, 2, 0, 1, 2, 4, 5])
    assert list(masks) == ["oracle"] * 3 + ["none"] * 3 + ["oracle"] * 2
    np.testing.assert_array_equal(
        jax.random.key_data(run_keys), jax.random.key_data(keys)[index]
    )  # run i plays its episode with that episode's key: runs on one episode pair up
    np.testing.assert_array_equal(plan.greedy(), [False] * 6 + [True] * 2)
    # Episode i of a batch of K θ acts with θ[i mod K]; a single θ is one row for every run.
    np.testing.assert_array_equal(plan.theta()["eta"], [0.1, 0.2, 0.1, 0.1, 0.2, 0.1, 0.3, 0.3])
    n = len(index)
    results = EpisodeResults(
        success=np.arange(n) % 2 == 0,
        collided=np.arange(n) % 2 == 1,
        timed_out=np.zeros(n, bool),
        collided_with=np.zeros((n, 3), bool),
        decisions=np.arange(n),
        path_length=np.arange(n) * 1.5,
        min_clearance=np.zeros(n),
        tipping_margin=np.zeros(n),
    )
    split = plan.split(results)
    assert list(split) == [
        ("irl", "sample", 0, "oracle"),
        ("irl", "sample", 0, "none"),
        ("irl", "greedy", 1, "oracle"),
    ]
    np.testing.assert_array_equal(split[("irl", "sample", 0, "none")]["path_length"], [4.5, 6, 7.5])
    np.testing.assert_array_equal(split[("irl", "greedy", 1, "oracle")]["success"], [True, False])


def test_the_study_s_irl_thetas_embed_each_agent_in_the_full_module_set():
    from excavator_jax.irl.modules import modules_by_name
    from excavator_jax.runs.artefacts import Fit
    from excavator_jax.studies.study.thetas import EXPERT_FULL_SET, IRL_AGENTS, study_thetas

    paper = modules_by_name(study_record.PAPER_MODULES)
    fit = Fit({"r": [0.3, 0.7], "gamma": [0.9, 0.6], "eta": 0.05}, paper, None, {})
    draws = {"r": [[0.2, 0.8], [0.4, 0.6], [0.5, 0.5]], "gamma": [[0.8, 0.7]] * 3, "eta": [0.1] * 3}
    posterior = Fit(draws, paper, None, {})
    path_modules = modules_by_name("obstacle_avoidance,path_placement")
    path_fit = Fit({"r": [0.4, 0.6], "gamma": [0.7, 0.95], "eta": 0.02}, path_modules, None, {})
    thetas = study_thetas(fit, posterior, path_fit)
    assert tuple(thetas) == IRL_AGENTS
    assert EXPERT_FULL_SET[2] == "path_placement"
    np.testing.assert_allclose(thetas["irl"]["r"], [0.3, 0.7, 0.0])  # no weight on the path
    np.testing.assert_allclose(thetas["irl_posterior"]["r"][:, :2], draws["r"])
    np.testing.assert_allclose(thetas["irl_prior"]["r"], [0.5, 0.5, 0.0])
    np.testing.assert_allclose(thetas["irl_target_only"]["r"], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(thetas["irl_obstacle_only"]["r"], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(thetas["irl_path"]["r"], [0.4, 0.0, 0.6])  # none on the target
    np.testing.assert_allclose(thetas["irl_path"]["gamma"][[0, 2]], [0.7, 0.95])
    assert all(t["eta"] == fit.theta["eta"] for a, t in thetas.items() if a in ("irl", "irl_prior"))


def test_recorded_demonstrations_are_recorded_once_then_read(tmp_path, still_demos):
    from excavator_jax.runs import demos
    from excavator_jax.studies.study.human_source import recorded_demos

    file = str(tmp_path / "human" / "demos.npz")
    os.makedirs(os.path.dirname(file))
    demos.save_demos(file, still_demos)
    # With the file there, nothing is recorded: no demonstrator, environment or program needed.
    again = recorded_demos(file, None, 0, None, None, None)
    np.testing.assert_array_equal(again.actions, still_demos.actions)
    np.testing.assert_array_equal(again.lengths, still_demos.lengths)
