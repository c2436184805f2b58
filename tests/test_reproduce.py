"""`excavator-jax reproduce --quick` end to end: every stage, every output, a resumed rerun, and
a rerun whose fit fails while the expert is evaluated beside it."""

import json
import os
import time

import pytest

from excavator_jax.apps.cli import main
from excavator_jax.runs import fitting

pytestmark = pytest.mark.slow  # end to end: left out of the fast tier


def test_reproduce_quick_writes_results_report_and_resumes(
    tmp_path, capsys, pool_programs, monkeypatch
):
    out = str(tmp_path / "results")
    with pool_programs() as programs:
        assert main(["reproduce", "--quick", "--out", out]) == 0
    # Every agent, the expert's demonstrations included, ran on one compiled pool program.
    assert len(programs) == 1
    results = json.loads(open(os.path.join(out, "results.json")).read())
    assert list(results) == [
        "protocol",
        "paper",
        "lhs",
        "decoding",
        "fit",
        "bc_grid",
        "timing_s",
        "versions",
        "compile",
    ]
    # What it compiled (the suite's other tests compiled some of its programs already).
    budget = results["compile"]
    assert set(budget) == {"programs", "backend_compile_s", "trace_lower_s", "cache_hits"}
    assert budget["programs"] >= len(programs) and budget["backend_compile_s"] > 0
    agents = {"irl", "irl_target_only", "bc", "expert"}
    assert set(results["paper"]) == agents == set(results["lhs"])
    # Both decodings of every agent, on the same 30 and LHS episodes; the paper's table keeps
    # each agent's own decoding.
    assert set(results["decoding"]) == {"greedy", "sample"}
    for decoding, parts in results["decoding"].items():
        assert set(parts) == {"paper", "lhs"}
        for part in parts.values():
            assert set(part) == agents
            assert all(s["decoding"] == decoding for s in part.values())
    assert results["paper"]["bc"] == results["decoding"]["greedy"]["paper"]["bc"]
    assert results["paper"]["irl"] == results["decoding"]["sample"]["paper"]["irl"]
    assert results["lhs"]["irl"]["mask"] == "oracle"
    assert results["decoding"]["greedy"]["paper"]["irl_target_only"]["n_episodes"] == 30
    for summary in results["paper"].values():
        assert summary["n_episodes"] == 30
        lo, hi = summary["success_ci95"]
        assert 0.0 <= lo <= summary["success_rate"] <= hi <= 1.0
    assert results["protocol"]["train_episodes"] == 40
    assert set(results["bc_grid"]) == {"best", "table"}
    report = open(os.path.join(out, "report.md")).read()
    for figure in (
        "fig_traces.png",
        "fig_trajectories.png",
        "fig_failures.png",
        "fig_difficulty.png",
    ):
        assert figure in report and os.path.exists(os.path.join(out, figure))
    # Every success rate in the report's paper table comes from this run.
    assert f"{results['paper']['irl']['success_rate']:.0%}" in report
    assert "## Both decodings, same episodes" in report
    # A rerun with the same arguments continues from the finished stages: same results.
    assert main(["reproduce", "--quick", "--out", out]) == 0
    again = json.loads(open(os.path.join(out, "results.json")).read())
    for key in ("protocol", "paper", "lhs", "decoding", "fit", "bc_grid"):
        assert again[key] == results[key]
    # The rerun only picked the results up; each stage's time still says what it cost.
    assert again["timing_s"]["this_run"] < results["timing_s"]["this_run"]
    assert again["compile"]["programs"] < budget["programs"]
    for stage, seconds in results["timing_s"].items():
        if stage != "this_run":
            assert again["timing_s"][stage] >= seconds
    # After the demonstrations, the expert's evaluation waits for neither the fit nor BC: a fit
    # that waits for the expert's results and then fails stops the run with its own error, the
    # expert's results written and the finished run's results.json left as it was.
    stages = os.path.join(out, "stages")
    expert_run = os.path.join(stages, "eval_paper_expert_sample.json")
    for name in os.listdir(stages):
        if name.startswith(("fit", "eval_paper_irl", "eval_lhs_irl", "traj_paper_irl")):
            os.remove(os.path.join(stages, name))
    os.remove(expert_run)

    def fit_after_the_expert(*args, **kwargs):
        deadline = time.monotonic() + 120
        while not os.path.exists(expert_run):
            assert time.monotonic() < deadline, "the expert's evaluation waited for the fit"
            time.sleep(0.05)
        raise RuntimeError("the fit fails")

    monkeypatch.setattr(fitting, "fit_demos", fit_after_the_expert)
    finished = open(os.path.join(out, "results.json")).read()
    with pytest.raises(RuntimeError, match="the fit fails"):
        main(["reproduce", "--quick", "--out", out])
    assert not os.path.exists(os.path.join(stages, "fit.json"))
    assert not any(n.startswith("eval_paper_irl") for n in os.listdir(stages))
    assert open(os.path.join(out, "results.json")).read() == finished
