import json
import os
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from excavator_jax.agents.policy import random_policy
from excavator_jax.apps.cli import main
from excavator_jax.runs import evaluation


def test_wilson_interval_known_values():
    from scipy.stats import binomtest

    for k, n in [(22, 30), (9, 30), (730, 1000)]:
        ref = binomtest(k, n).proportion_ci(method="wilson")
        lo, hi = evaluation.wilson_interval(k, n)
        assert lo == pytest.approx(ref.low, abs=1e-9) and hi == pytest.approx(ref.high, abs=1e-9)
    assert evaluation.wilson_interval(0, 10)[0] == 0.0
    assert evaluation.wilson_interval(10, 10)[1] == 1.0


@pytest.fixture(scope="module")
def random_eval(env, scenarios):
    """The eight episodes in one default chunk (a queue of ``MIN_SLOTS``): the program of every
    small random run, the command line's and the demonstrations' in other files."""
    return evaluation.evaluate(random_policy(), scenarios, 3, env=env, progress=False)


def test_summary_has_the_contract_keys(random_eval):
    summary, results = random_eval
    for key in (
        "policy",
        "n_episodes",
        "success_rate",
        "success_ci95",
        "collision_rate",
        "timeout_rate",
        "path_length_m",
        "decisions",
        "timing_s",
    ):
        assert key in summary
    assert summary["n_episodes"] == 8
    outcomes = results.success.astype(int) + results.collided + results.timed_out
    assert np.all(outcomes == 1)
    assert summary["timeout_rate"] == pytest.approx(results.timed_out.mean())
    assert set(summary["decisions"]) == {"mean", "median"}


def test_the_tipping_margin_is_reported_where_the_machine_has_one(random_eval):
    """The servo machine's episodes have no tipping margin (NaN): no summary key, no column.
    The hydraulic machine's do: its smallest, median and the episodes that would have tipped,
    and a ``tipping_margin_m`` column."""
    summary, servo = random_eval
    assert np.all(np.isnan(servo.tipping_margin))
    assert "tipping_margin_m" not in summary
    assert "tipping_margin_m" not in evaluation.episodes_csv(servo).splitlines()[0]
    margins = np.linspace(-0.25, 1.5, servo.success.size).astype(np.float32)
    hydraulic = servo._replace(tipping_margin=margins)
    tipping = evaluation.summarize(hydraulic, "p")["tipping_margin_m"]
    assert tipping["min"] == pytest.approx(-0.25) and tipping["tipped"] == 1  # 0.0 has not
    assert tipping["median"] == pytest.approx(float(np.median(margins)), abs=1e-6)
    rows = evaluation.episodes_csv(hydraulic).splitlines()
    assert rows[0].endswith(",tipping_margin_m") and rows[1].endswith(",-0.2500")


def test_deterministic_across_chunk_sizes(env, scenarios, random_eval):
    _, a = random_eval
    _, b = evaluation.evaluate(random_policy(), scenarios, 3, env=env, chunk_size=3, progress=False)
    assert evaluation.episodes_csv(a) == evaluation.episodes_csv(b)


def test_trajectories_of_the_first_episodes_only(env, scenarios, random_eval):
    """``trajectories=K`` keeps the first K episodes' paths (whole chunks after them keep none),
    the same as ``trajectories=True`` gives for them; the outcomes are every episode's."""
    run = lambda kept: evaluation.rollout_episodes(
        random_policy(),
        scenarios,
        3,
        env=env,
        chunk_size=3,
        progress=False,
        trajectories=kept,
    )
    results, every = run(True)
    first, some = run(4)
    assert evaluation.episodes_csv(first) == evaluation.episodes_csv(random_eval[1])
    assert some.qpos.shape[0] == 4 and every.qpos.shape[0] == len(scenarios)
    np.testing.assert_array_equal(some.qpos, every.qpos[:4])
    np.testing.assert_array_equal(some.action, every.action[:4])
    _, none = run(0)
    assert none is None


@pytest.mark.slow
def test_cli_evaluate_writes_json_and_csv(tmp_path, capsys):
    s, e = str(tmp_path / "s.npz"), str(tmp_path / "e.json")
    assert main(["scenarios", "--n", "3", "--out", s]) == 0
    assert (
        main(["evaluate", "--policy", "random", "--scenarios", s, "--out", e, "--chunk-size", "3"])
        == 0
    )
    summary = json.loads(open(e).read())
    assert summary["n_episodes"] == 3 and summary["policy"] == "random"
    rows = open(str(tmp_path / "e_episodes.csv")).read().splitlines()
    assert len(rows) == 4 and rows[0].startswith("episode,success")


#: Prepended to a script run in a process of its own: at exit it writes, to standard error, how
#: many times the queue's reset and the pool were compiled (``jax.monitoring``'s backend-compile
#: events, one per compilation or persistent-cache read). ``rollout.run_pool`` lowers the pool
#: from the reset's output shapes while the reset compiles: were those shapes' shardings not the
#: reset's, the real call would compile the pool a second time.
_COUNT_POOL_COMPILES = """
import atexit, collections, sys
import jax
_compiled = collections.Counter()
def _listen(event, duration, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
        _compiled[kwargs.get("fun_name")] += 1
jax.monitoring.register_event_duration_secs_listener(_listen)
atexit.register(lambda: print(
    "compiled reset", _compiled["jit(reset_queue)"], "pool", _compiled["jit(run_pool_from_starts)"],
    file=sys.stderr,
))
"""


@pytest.mark.slow
def test_two_forced_devices_match_one(random_eval, scenarios, tmp_path):
    """Sharded over two CPU devices, five episodes padded into a queue of 16 (parts of 8: 3 and
    2 episodes) give the episodes of the single-device run in this process, and the reset and
    the pool compile once each."""
    devices = 'import os\nos.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"\n'
    run = textwrap.dedent(
        """
        import excavator_jax as ex
        from excavator_jax.agents.policy import random_policy
        from excavator_jax.runs import evaluation
        assert len(jax.devices()) == 2
        ex.enable_compilation_cache()
        sc = ex.load_scenarios(sys.argv[1])
        results = evaluation.rollout_episodes(
            random_policy(), sc, 3, chunk_size=8, queue=16, progress=False
        )
        print(evaluation.episodes_csv(results), end="")
        """
    )
    script = devices + _COUNT_POOL_COMPILES + run
    from excavator_jax.sim.scenarios import save_scenarios

    first = str(tmp_path / "first5.npz")
    save_scenarios(first, scenarios[:5])  # the fixture's first five episodes
    two = subprocess.run(
        [sys.executable, "-c", script, first], capture_output=True, text=True, check=True
    )
    one = evaluation.episodes_csv(random_eval[1]).splitlines()[:6]  # the header and 5 episodes
    assert two.stdout.splitlines() == one
    assert "compiled reset 1 pool 1" in two.stderr


_KILLED_AFTER_ONE_CHUNK = _COUNT_POOL_COMPILES + textwrap.dedent(
    """
    import os, signal, sys
    from excavator_jax.runs import chunks, rollout
    from excavator_jax.apps.cli import main

    if sys.argv[1] == "kill":
        save = chunks.Checkpoint.save
        def save_then_die(self, *args):
            save(self, *args)
            os.kill(os.getpid(), signal.SIGKILL)  # kill -9 once one chunk is on disk
        chunks.Checkpoint.save = save_then_die
    else:
        run = rollout.ChunkRunner.__call__
        def counted(self, start):
            print("ran chunk", start, file=sys.stderr)
            return run(self, start)
        rollout.ChunkRunner.__call__ = counted
    sys.exit(main(sys.argv[2:]))
    """
)


@pytest.mark.slow
def test_evaluate_resumes_after_kill_9(tmp_path, scenarios, random_eval):
    """Killed mid-run, a rerun with the same arguments finishes the remaining chunks only, and
    its outputs equal an uninterrupted run's."""
    from excavator_jax.sim.scenarios import save_scenarios

    s, e = str(tmp_path / "s.npz"), str(tmp_path / "e.json")
    save_scenarios(s, scenarios)
    args = ["evaluate", "--policy", "random", "--scenarios", s, "--out", e, "--seed", "3"]
    args += ["--chunk-size", "3", "--slots", "3"]
    # One CPU device whatever the machine's cores, chunks of three: the program of
    # test_deterministic_across_chunk_sizes (and of the command line's chunks of three in
    # test_cli_evaluate_writes_json_and_csv), found in the session's compilation cache.
    env = dict(os.environ, EXCAVATOR_JAX_CPU_DEVICES="1")
    run = lambda mode: subprocess.run(
        [sys.executable, "-c", _KILLED_AFTER_ONE_CHUNK, mode, *args],
        capture_output=True,
        text=True,
        env=env,
    )
    killed = run("kill")
    assert killed.returncode == -9
    assert not os.path.exists(e)
    assert sorted(os.listdir(e + ".partial")) == ["chunk_00000000.npz", "stamp.json"]
    resumed = run("resume")
    assert resumed.returncode == 0, resumed.stderr
    # (The progress bar shares standard error: find the marks within its lines.)
    assert re.findall(r"ran chunk (\d+)", resumed.stderr) == ["3", "6"]
    assert "compiled reset 1 pool 1" in resumed.stderr  # one device: two chunks, one program
    assert not os.path.exists(e + ".partial")
    summary, results = random_eval
    assert open(str(tmp_path / "e_episodes.csv")).read() == evaluation.episodes_csv(results)
    written = json.loads(open(e).read())
    for key in ("success_rate", "success_ci95", "path_length_m", "decisions", "n_episodes"):
        assert written[key] == summary[key]
