"""Runs over many processes (``core.processes``, ``jax.distributed``) on this machine's loopback:
each process one CPU device, results equal to one process's, a killed process a clean failure
that a rerun resumes from."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

import launch
import numpy as np
import pytest

from excavator_jax.apps.cli import main
from excavator_jax.core import processes
from excavator_jax.core.errors import UsageError

# -- flags ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "flags, message",
    [
        (("127.0.0.1:80", 2, 2), "--process-id: expected 0 to 1 with --num-processes 2, got 2"),
        (("127.0.0.1:80", 2, -1), "--process-id: expected 0 to 1"),
        (("localhost", 2, 0), "--coordinator: expected HOST:PORT, got 'localhost'"),
        (("host:99999", 2, 0), "--coordinator: expected HOST:PORT"),
        (("127.0.0.1:80", None, 0), "--num-processes: needed with"),
        ((None, 2, None), "--coordinator, --process-id: needed with --num-processes"),
    ],
)
def test_bad_process_flags_name_what_is_wrong(flags, message):
    with pytest.raises(UsageError, match="^" + message.replace("(", r"\(")):
        processes.check_flags(*flags)


def test_bad_process_flags_exit_2_with_one_line_and_write_nothing(tmp_path, capsys):
    out = tmp_path / "e.json"
    argv = ["evaluate", "--policy", "random", "--scenarios", "s.npz", "--out", str(out)]
    argv += ["--coordinator", "127.0.0.1:8476", "--num-processes", "2", "--process-id", "5"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: --process-id: expected 0 to 1")
    assert os.listdir(tmp_path) == []


@pytest.mark.slow
def test_a_coordinator_that_cannot_be_reached_exits_2_with_one_line(tmp_path):
    # Process 1 of 2 on a port where no coordinator listens.
    env = dict(launch.ENV, EXCAVATOR_JAX_CONNECT_S="3")
    argv = [sys.executable, "-m", "excavator_jax", "evaluate", "--policy", "random"]
    argv += [
        "--scenarios",
        "s.npz",
        "--out",
        "e.json",
        "--coordinator",
        f"127.0.0.1:{launch.port()}",
    ]
    argv += ["--num-processes", "2", "--process-id", "1"]
    done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --coordinator 127.0.0.1:"), lines
    assert "could not join the run within 3 s" in lines[0]
    assert os.listdir(tmp_path) == []


def test_a_slurm_job_step_is_detected_and_a_plain_shell_is_not(monkeypatch):
    for name in processes.LAUNCHERS:
        monkeypatch.delenv(name, raising=False)
    assert processes.detected() is None  # no launcher: a single process, JAX not asked
    slurm = dict(
        SLURM_JOB_ID="4242",
        SLURM_STEP_NODELIST="node[007-009],gpu1",
        SLURM_NTASKS="3",
        SLURM_PROCID="2",
        SLURM_LOCALID="0",
    )
    for name, value in slurm.items():
        monkeypatch.setenv(name, value)
    # JAX's own detection: the first node, a port derived from the job id.
    assert processes.detected() == (f"node007:{4242 % 4096 + 61440}", 3, 2)
    monkeypatch.setenv("SLURM_NTASKS", "1")
    assert processes.detected() is None  # a job of one task runs alone


# -- the runtime's collectives, on their own -----------------------------------------------

SHARE = textwrap.dedent(
    """
    import json, sys
    from excavator_jax.core import processes
    port, count, index = sys.argv[1:]
    procs = processes.connect(f"127.0.0.1:{port}", int(count), int(index))
    seen = []
    computed = lambda i: seen.append(i) or i * i
    out = list(procs.share(range(7), computed, lambda v: str(v).encode(), int, "squares"))
    first = list(procs.share([5, 6], lambda i: -i, lambda v: str(v).encode(), int, "m", main=True))
    told = procs.broadcast({"from": procs.index}, "who")
    procs.barrier("end")
    print(json.dumps({"out": out, "seen": seen, "first": first, "told": told}))
    """
)


@pytest.mark.parametrize("count", [2, 3])
def test_shared_loops_run_each_item_once_and_give_every_process_all(tmp_path, count):
    port = launch.port()
    procs = []
    for i in range(count):
        files = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
        argv = [sys.executable, "-c", SHARE, str(port), str(count), str(i)]
        procs.append(
            subprocess.Popen(argv, env=launch.ENV, text=True, stdout=files[0], stderr=files[1])
        )
        procs[-1].files = files
    records = []
    for rc, out, err in launch.finish(procs, timeout=120):
        assert rc == 0, err
        records.append(json.loads(out.strip().splitlines()[-1]))
    for index, r in enumerate(records):
        assert r["out"] == [i * i for i in range(7)]
        assert r["seen"] == [i for i in range(7) if i % count == index]  # computed here only
        assert r["first"] == [-5, -6]
        assert r["told"] == {"from": 0}


class _Silent:
    """A key-value client whose waits fail as the runtime's do."""

    def __init__(self, message):
        self.message = message

    def blocking_key_value_get_bytes(self, key, timeout_ms):
        raise RuntimeError(self.message)

    wait_at_barrier = blocking_key_value_get_bytes


@pytest.mark.parametrize(
    "message, cause",
    [
        ("DEADLINE_EXCEEDED: Deadline Exceeded", "gave up waiting for {} after 5 s"),
        (
            "UNAVAILABLE: recvmsg:Connection reset by peer",
            "the coordinator was lost while waiting for {}",
        ),
    ],
)
def test_a_wait_that_fails_says_the_run_stopped_and_why(message, cause):
    procs = processes.Processes(count=3, index=1, client=_Silent(message), wait_s=5)
    waits = {
        "ready from process 0": lambda: procs.broadcast(1, "ready"),
        "the others at end": lambda: procs.barrier("end"),
    }
    for what, wait in waits.items():
        with pytest.raises(processes.LostProcess) as caught:
            wait()
        line = str(caught.value)
        assert line.startswith(f"process 1 of 3: the run stopped ({cause.format(what)}"), line
        assert message in line and line.endswith("on every process to resume")


def test_an_error_starts_on_a_line_of_its_own_after_a_progress_bar(capsys):
    from tqdm.auto import tqdm

    from excavator_jax.apps import cli, supervise

    bar = tqdm(total=10, desc="evaluate", leave=False)  # left open, as an exception leaves it
    bar.update(1)
    cli._print_error("process 1 of 3: the run stopped (why)")
    assert capsys.readouterr().err.splitlines()[-1] == (
        "error: process 1 of 3: the run stopped (why)"
    )
    read, write = os.pipe()
    os.write(write, b"a line\n\revaluate:  10%|#   | 1/10")
    os.close(write)
    watch = supervise._Filter(os.fdopen(read, "rb"))
    watch.run()
    assert watch.mid_line  # so the watcher's own line begins with a line end
    assert capsys.readouterr().err == "a line\n\revaluate:  10%|#   | 1/10"
    assert not watch.ended_by_itself(-9) and watch.ended_by_itself(1)  # a signal; a traceback


def test_the_runtime_ending_a_process_is_told_from_its_own_failure(capsys):
    from excavator_jax.apps import supervise

    runtime = b"E1224 17:45:49.477568   25738 agent.cc:289] Polled an error. Details follow\n"
    read, write = os.pipe()
    os.write(write, b"\revaluate:  10%|#   | 1/10" + runtime + b"more of the runtime\n")
    os.close(write)
    watch = supervise._Filter(os.fdopen(read, "rb"))
    watch.run()
    # The runtime's line, though it follows the bar on one line, is held back, and all after it.
    assert capsys.readouterr().err == "\revaluate:  10%|#   | 1/10"
    assert watch.held == [runtime, b"more of the runtime\n"] and watch.mid_line
    assert watch.cause() == "Polled an error"
    # The runtime ends a process with status 1 and no error of the process's own: not by itself.
    assert not watch.ended_by_itself(1) and watch.ended_by_itself(0)
    error = b"error: process 1 of 3: the run stopped (...)\n"
    watch.held.append(error)
    assert watch.ended_by_itself(1)  # the process's own error, after the runtime's lines
    # Its error alone is passed on, on a line of its own after the bar.
    assert watch.kept(1) == b"\n" + error
    assert watch.kept(0) == b"\n" + runtime + b"more of the runtime\n" + error


CACHED = textwrap.dedent(
    """
    import sys
    import jax, jax.numpy as jnp
    from excavator_jax.core import processes
    from excavator_jax.core.cache import enable_compilation_cache
    port, index = sys.argv[1:]
    processes.connect(f"127.0.0.1:{port}", 2, int(index))
    enable_compilation_cache()
    jax.jit(lambda x: jnp.sin(x) * 3.0 + x)(jnp.arange(5.0)).block_until_ready()
    processes.current().barrier("compiled")
    """
)


@pytest.mark.slow
def test_every_process_writes_its_programs_to_the_persistent_cache(tmp_path):
    # On a CPU a process's programs hold its own devices: JAX alone would cache process 0's only.
    env = dict(launch.ENV, EXCAVATOR_JAX_CACHE=str(tmp_path / "cache"))
    port = launch.port()
    procs = []
    for i in range(2):
        argv = [sys.executable, "-c", CACHED, str(port), str(i)]
        procs.append(subprocess.Popen(argv, env=env, stderr=subprocess.DEVNULL))
    assert [p.wait(120) for p in procs] == [0, 0]
    names = os.listdir(tmp_path / "cache")
    entries = [n for n in names if n.startswith("jit__lambda") and n.endswith("-cache")]
    assert len(entries) == 2, names  # one per process: their keys differ


# -- the commands ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("processes")
    path = str(folder / "s.npz")
    assert main(["scenarios", "--n", "20", "--seed", "5", "--out", path]) == 0
    return path


@pytest.fixture(scope="module")
def one_process(scenario_file, tmp_path_factory):
    """``evaluate`` of the random policy in one process, the reference."""
    folder = tmp_path_factory.mktemp("one")
    argv = ["evaluate", "--policy", "random", "--scenarios", scenario_file, "--out", "e.json"]
    argv += ["--chunk-size", "2"]  # ten chunks
    ((rc, _, err),) = launch.run(argv, 1, folder)
    assert rc == 0, err
    return argv, folder


@pytest.mark.slow
@pytest.mark.parametrize("count", [2, 3])
def test_evaluate_over_processes_equals_one_process(one_process, tmp_path, count):
    argv, reference = one_process
    runs = launch.run(argv, count, tmp_path)
    for rc, _, err in runs:
        assert rc == 0, err
    assert "wrote e.json" in runs[0][1]
    assert all("process 0 writes e.json" in out for _, out, _ in runs[1:])
    one = json.loads((reference / "e.json").read_text())
    many = json.loads((tmp_path / "e.json").read_text())
    assert (one["processes"], many["processes"]) == (1, count)
    assert (one["devices"], many["devices"]) == (1, count)
    assert launch.without_run_facts(many) == launch.without_run_facts(one)
    assert (tmp_path / "e_episodes.csv").read_text() == (reference / "e_episodes.csv").read_text()
    assert sorted(os.listdir(tmp_path)) == ["e.json", "e_episodes.csv"]  # the chunks removed


def _first_chunk_kept(procs, folder):
    """Wait until process 0 has kept a finished chunk of ``e.json``; its checkpoint folder."""
    partial = folder / "e.json.partial"
    deadline = time.time() + 300
    while not (partial.exists() and any(n.startswith("chunk_") for n in os.listdir(partial))):
        assert time.time() < deadline and procs[0].poll() is None, "no chunk was finished"
        time.sleep(0.05)
    return partial


@pytest.mark.slow
def test_a_killed_process_stops_the_others_with_one_line_and_a_rerun_resumes(one_process, tmp_path):
    argv, reference = one_process
    procs = launch.start(argv, 2, tmp_path)
    partial = _first_chunk_kept(procs, tmp_path)
    procs[1].send_signal(signal.SIGKILL)
    began = time.time()
    (rc, _, err), _ = launch.finish(procs, timeout=120)
    assert time.time() - began < 60  # within the heartbeat's 10 s and the runtime's polling
    assert rc == 1
    lines = err.strip().splitlines()
    assert lines[-1].startswith("error: process 0 of 2: the run stopped"), lines[-1]
    assert "Check failure" not in err and "@ 0x" not in err  # no native stack trace
    kept = sorted(n for n in os.listdir(partial) if n.startswith("chunk_"))
    assert kept and not (tmp_path / "e.json").exists()
    # The rerun keeps the finished chunks and gives the uninterrupted result.
    rerun = launch.run(argv, 2, tmp_path)
    for rc, _, err in rerun:
        assert rc == 0, err
    assert f"resuming: {len(kept)} of 10 chunks finished" in rerun[0][2]
    assert (tmp_path / "e_episodes.csv").read_text() == (reference / "e_episodes.csv").read_text()
    one = json.loads((reference / "e.json").read_text())
    assert launch.without_run_facts(json.loads((tmp_path / "e.json").read_text())) == (
        launch.without_run_facts(one)
    )


@pytest.mark.slow
def test_a_killed_coordinator_stops_the_others_with_one_line(one_process, tmp_path):
    argv, _ = one_process
    procs = launch.start(argv, 3, tmp_path)
    _first_chunk_kept(procs, tmp_path)
    procs[0].send_signal(signal.SIGKILL)
    for index, (rc, _, err) in enumerate(launch.finish(procs, timeout=120)[1:], start=1):
        assert rc == 1
        last = err.strip().splitlines()[-1]
        assert last.startswith(f"error: process {index} of 3: the run stopped"), last
        assert "Check failure" not in err


@pytest.fixture(scope="module")
def fit_file(scenario_file, tmp_path_factory):
    folder = tmp_path_factory.mktemp("fit")
    d, f = str(folder / "d.npz"), str(folder / "fit.json")
    assert main(["demos", "--scenarios", scenario_file, "--policy", "random", "--out", d]) == 0
    argv = ["fit", "--demos", d, "--out", f, "--chains", "2", "--warmup", "100"]
    assert main([*argv, "--samples", "100"]) == 0
    return f


@pytest.mark.slow
def test_evaluate_draws_over_processes_equals_one_process(scenario_file, fit_file, tmp_path):
    argv = ["evaluate", "--policy", f"irl:{fit_file}", "--scenarios", scenario_file, "--draws"]
    argv += ["2", "--out", "e.json", "--chunk-size", "16"]  # 40 runs: three chunks
    (one, _), (many, _) = (tmp_path / "one", 1), (tmp_path / "two", 2)
    for folder, count in ((one, 1), (many, 2)):
        folder.mkdir()
        for rc, _, err in launch.run(argv, count, folder):
            assert rc == 0, err
    a, b = (json.loads((f / "e.json").read_text()) for f in (one, many))
    assert a["n_episodes"] == 40 and a["draws"]["n"] == 2
    assert launch.without_run_facts(a) == launch.without_run_facts(b)
    assert (one / "e_episodes.csv").read_text() == (many / "e_episodes.csv").read_text()


@pytest.mark.slow
def test_calibrate_over_processes_equals_one_process(tmp_path):
    argv = ["calibrate", "--n", "3", "--episodes", "2", "--out", "c.json"]
    records = {}
    for count in (1, 2, 3):
        folder = tmp_path / str(count)
        folder.mkdir()
        for rc, _, err in launch.run(argv, count, folder):
            assert rc == 0, err
        records[count] = json.loads((folder / "c.json").read_text())
        assert records[count]["processes"] == count
        assert sorted(os.listdir(folder)) == ["c.json", "c_ranks.png"]
    one = launch.without_run_facts(records[1])
    assert launch.without_run_facts(records[2]) == one
    assert launch.without_run_facts(records[3]) == one  # one fit each


@pytest.mark.slow
def test_a_study_over_three_processes_equals_one_process(tmp_path):
    # Two seeds over three processes: process 2 runs no seed, only its share of the chunks.
    argv = ["study", "--quick", "--no-human", "--mask", "oracle", "--episodes", "8", "--out", "s"]
    for count in (1, 3):
        (tmp_path / str(count)).mkdir()
        for rc, _, err in launch.run(argv, count, tmp_path / str(count)):
            assert rc == 0, err
    one, three = (json.loads((tmp_path / f"{c}/s/study.json").read_text()) for c in (1, 3))
    assert (one["processes"], three["processes"]) == (1, 3)
    assert launch.without_run_facts(three) == launch.without_run_facts(one)
    with np.load(tmp_path / "1/s/episodes.npz") as a, np.load(tmp_path / "3/s/episodes.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
