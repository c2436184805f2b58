"""``experiments/targets.py``: the line it times is the README's, its verdicts follow the limits,
and a sitting's record is written target by target (no JAX: the measures are stubbed)."""

import json
import os
import sys

import pytest

from experiments import targets


def test_the_timed_test_line_is_the_readme_s():
    readme = open(os.path.join(os.path.dirname(__file__), "..", "README.md")).read()
    assert f"```bash\n{targets.TEST_LINE}\n```" in readme


@pytest.mark.parametrize(
    "name, figure, extra, expected",
    [
        ("quick", 59.9, True, "met"),
        ("quick", 60.0, True, "met"),
        ("quick", 60.1, True, "missed"),
        ("quick", None, True, "missed"),
        ("bench", 500.0, False, "missed"),
        ("tests", 599.0, True, "met"),
    ],
)
def test_a_verdict_follows_the_limit(name, figure, extra, expected):
    assert targets.verdict(name, figure, extra) == expected


def test_the_bench_needs_both_ratios_and_the_same_success():
    good = {
        "eval_irl": {"ratio": 2.97, "jax_success": 0.418, "native_success": 0.418},
        "env": {"ratio": 3.12},
    }
    assert targets.bench_checks(good)["ok"]
    slow = dict(good, env={"ratio": 1.99})
    assert not targets.bench_checks(slow)["ok"]
    differ = dict(good, eval_irl=dict(good["eval_irl"], native_success=0.42))
    assert not targets.bench_checks(differ)["ok"]
    assert not targets.bench_checks({})["ok"]  # a bench that wrote nothing


def test_a_process_is_timed_with_its_cpu_and_exit_status(tmp_path):
    code = "import sys; sum(i * i for i in range(3_000_000)); sys.exit(3)"
    log = str(tmp_path / "log")
    run = targets.run_process([sys.executable, "-c", code], str(tmp_path), dict(os.environ), log)
    assert run.rc == 3 and run.wall_s > 0 and run.user_s > 0
    assert len(run.load_before) == len(run.load_after) == 3


def test_each_target_gets_an_empty_cache(tmp_path):
    env = targets.empty_cache_env(str(tmp_path), "quick")
    folder = env["EXCAVATOR_JAX_CACHE"]
    open(os.path.join(folder, "entry"), "w").close()
    assert os.listdir(targets.empty_cache_env(str(tmp_path), "quick")["EXCAVATOR_JAX_CACHE"]) == []


def test_a_sitting_records_every_target_and_fails_on_a_miss(tmp_path, monkeypatch):
    run = targets.Run(0, 61.0, 100.0, 2.0, [1.0] * 3, [1.5] * 3)

    def fake(work, name, cli):
        figure = {"quick": 61.0, "reproduce": 190.0}[name]
        return targets.entry(name, run, figure)

    monkeypatch.setattr(targets, "measure_reproduce", fake)
    out = str(tmp_path / "t.json")
    argv = ["--only", "quick,reproduce", "--work", str(tmp_path / "w"), "--out", out, "--no-gauge"]
    assert targets.main(argv) == 1
    record = json.load(open(out))
    assert set(record["targets"]) == {"quick", "reproduce"}
    assert record["commit"] == targets._commit(os.path.dirname(os.path.dirname(targets.__file__)))
    assert record["targets"]["quick"]["status"] == "missed"
    assert record["targets"]["reproduce"] == dict(
        record["targets"]["reproduce"], status="met", figure_s=190.0, limit_s=300.0
    )
    assert targets.main(["--only", "reproduce"] + argv[2:]) == 0


def test_bad_targets_arguments_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        targets.main(["--only", "quick,fast", "--work", str(tmp_path)])
    assert e.value.code == 2 and "--only" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        targets.main(["--out", str(tmp_path), "--work", str(tmp_path)])
    assert e.value.code == 2 and "folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "rc, total, status", [(0, 42.0, "met"), (1, 42.0, "missed"), (0, None, "missed")]
)
def test_reproduce_is_read_by_its_own_timer(tmp_path, monkeypatch, rc, total, status):
    def fake_run(argv, cwd, env, log):
        assert os.listdir(env["EXCAVATOR_JAX_CACHE"]) == [] and "--quick" in argv
        out = argv[argv.index("--out") + 1]
        os.makedirs(out)
        if total is not None:
            json.dump({"timing_s": {"total": total}}, open(os.path.join(out, "results.json"), "w"))
        return targets.Run(rc, 50.0, 90.0, 3.0, [0.0] * 3, [1.0] * 3)

    monkeypatch.setattr(targets, "run_process", fake_run)
    got = targets.measure_reproduce(str(tmp_path), "quick", "excavator-jax")
    assert (got["figure_s"], got["status"], got["wall_s"]) == (total, status, 50.0)
    assert "argv" not in got
