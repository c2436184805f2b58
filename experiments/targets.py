"""The pipeline's speed targets measured in one sitting, each from an empty compilation cache.

Each target runs as a process of its own, one after another (never two at once: they share the
machine's cores), with a new, empty ``EXCAVATOR_JAX_CACHE`` folder under ``--work``:

* ``quick``: ``excavator-jax reproduce --quick``, ≤ 60 s by its own timer (``results.json``'s
  ``timing_s.total``);
* ``reproduce``: ``excavator-jax reproduce``, ≤ 300 s by its timer;
* ``bench``: ``excavator-jax bench``, ≤ 600 s for the process, with ``eval_irl`` and ``env``
  ratios ≥ 2 and the same success rate on both sides of ``eval_irl``;
* ``irl_lhs``: the IRL agent on 10,000 LHS episodes, ≤ 40 s for the first call, compilation
  included (``experiments.bench_irl_lhs``'s ``first_call_s``; its fit is made beforehand in a
  process with a cache of its own, so that nothing but the evaluation compiles in the timed one);
* ``tests``: the README's test line (:data:`TEST_LINE`: a fresh virtual environment, the
  install and the suite) in a fresh clone of the repository's ``HEAD``, ≤ 600 s.

For each it records the process's wall seconds, its user and system CPU seconds, the load
average before and after, and the figure its target reads, and says ``met`` or ``missed``. A
shared machine's speed can vary by a third within an hour, so a sitting first compiles the pieces
and pools of ``experiments.compile_pieces`` once (``gauge`` in the record; ``--no-gauge`` skips
it), a yardstick for comparing sittings. The exit status is 0 when every target is met, 1 when
one is missed.

    python -m experiments.targets [--only quick,reproduce,bench,irl_lhs,tests] [--work DIR]
        [--out T.json] [--no-gauge]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from typing import Any

from excavator_jax.core import fileio
from excavator_jax.core.errors import InputError

#: The README's test command, word for word (``tests/test_targets.py`` checks the README).
TEST_LINE = (
    'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[dev]" '
    "&& python -m pytest tests"
)

#: Seconds each target allows.
LIMITS = {"quick": 60.0, "reproduce": 300.0, "bench": 600.0, "irl_lhs": 40.0, "tests": 600.0}

#: The bench's ratios that must reach 2.
BENCH_RATIOS = ("eval_irl", "env")


@dataclasses.dataclass(frozen=True)
class Run:
    """One process: what it cost and how it ended."""

    rc: int
    wall_s: float
    user_s: float
    sys_s: float
    load_before: list[float]
    load_after: list[float]


def _children_cpu() -> tuple[float, float]:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime, usage.ru_stime


def run_process(argv: list[str], cwd: str, env: dict[str, str], log: str) -> Run:
    """Run ``argv`` to its end in ``cwd`` with ``env``, its output into ``log``."""
    load = list(os.getloadavg())
    user, system = _children_cpu()
    start = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.call(argv, cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - start
    user2, system2 = _children_cpu()
    return Run(
        rc,
        round(wall, 2),
        round(user2 - user, 2),
        round(system2 - system, 2),
        load,
        list(os.getloadavg()),
    )


def empty_cache_env(work: str, name: str) -> dict[str, str]:
    """This process's environment with ``EXCAVATOR_JAX_CACHE`` a new, empty folder."""
    folder = os.path.join(work, f"cache_{name}")
    shutil.rmtree(folder, ignore_errors=True)
    os.makedirs(folder)
    return dict(os.environ, EXCAVATOR_JAX_CACHE=folder)


def verdict(name: str, figure: float | None, extra_ok: bool = True) -> str:
    """``met`` when ``figure`` is within its limit (and ``extra_ok``), else ``missed``."""
    return "met" if figure is not None and figure <= LIMITS[name] and extra_ok else "missed"


def bench_checks(bench: dict) -> dict[str, Any]:
    """The bench's other conditions: each ratio ≥ 2, the same success on both sides."""
    ratios = {k: bench.get(k, {}).get("ratio") for k in BENCH_RATIOS}
    irl = bench.get("eval_irl", {})
    same = irl.get("jax_success") is not None and irl.get("jax_success") == irl.get(
        "native_success"
    )
    ok = all(r is not None and r >= 2.0 for r in ratios.values()) and same
    return {"ratios": ratios, "same_success": same, "ok": ok}


def _read_json(path: str) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def entry(name: str, run: Run, figure: float | None, ok: bool = True, **more) -> dict:
    """Target ``name``'s record: the process's costs (not its command line, which names this
    machine's folders), the figure, the limit and the verdict (``missed`` unless ``ok``)."""
    status = verdict(name, figure, ok)
    return dict(
        dataclasses.asdict(run), figure_s=figure, limit_s=LIMITS[name], status=status, **more
    )


def measure_reproduce(work: str, name: str, cli: str) -> dict:
    """``reproduce`` (``name`` "reproduce") or ``reproduce --quick`` ("quick"): its timer."""
    out = os.path.join(work, name)
    shutil.rmtree(out, ignore_errors=True)
    argv = [cli, "reproduce", "--out", out] + (["--quick"] if name == "quick" else [])
    run = run_process(argv, work, empty_cache_env(work, name), os.path.join(work, f"{name}.log"))
    timer = _read_json(os.path.join(out, "results.json")).get("timing_s", {}).get("total")
    return entry(name, run, timer, run.rc == 0)


def measure_bench(work: str, cli: str, repo: str) -> dict:
    """The whole ``bench``: the process's wall time."""
    out = os.path.join(work, "bench.json")
    argv = [cli, "bench", "--out", out]
    run = run_process(argv, repo, empty_cache_env(work, "bench"), os.path.join(work, "bench.log"))
    checks = bench_checks(_read_json(out))
    figure = run.wall_s if run.rc == 0 else None
    return entry("bench", run, figure, checks["ok"], checks=checks)


def measure_irl_lhs(work: str, repo: str) -> dict:
    """``experiments.bench_irl_lhs``'s first call, its fit made first with a cache of its own."""
    fit_dir = os.path.join(work, "irl_lhs")
    os.makedirs(fit_dir, exist_ok=True)
    code = f"from experiments.bench_draws import _fit; _fit({fit_dir!r}, 0)"
    prepared = run_process(
        [sys.executable, "-c", code],
        repo,
        empty_cache_env(work, "irl_lhs_fit"),
        os.path.join(work, "irl_lhs_fit.log"),
    )
    out = os.path.join(work, "irl_lhs.json")
    argv = [sys.executable, "-m", "experiments.bench_irl_lhs", "--repeats", "1"]
    argv += ["--work", fit_dir, "--out", out]
    run = run_process(argv, repo, empty_cache_env(work, "irl_lhs"), os.path.join(work, "irl.log"))
    record = _read_json(out)
    figure = record.get("first_call_s") if prepared.rc == 0 and run.rc == 0 else None
    return entry("irl_lhs", run, figure, record=record)


def measure_tests(work: str, repo: str) -> dict:
    """The README's test line in a fresh clone of ``repo``'s ``HEAD``: the line's wall time."""
    clone = os.path.join(work, "clone")
    shutil.rmtree(clone, ignore_errors=True)
    subprocess.check_call(["git", "clone", "-q", repo, clone])
    argv = ["bash", "-c", TEST_LINE]
    run = run_process(argv, clone, empty_cache_env(work, "tests"), os.path.join(work, "tests.log"))
    figure = run.wall_s if run.rc == 0 else None
    return entry("tests", run, figure, commit=_commit(clone))  # HEAD may have moved on


def _commit(repo: str) -> str | None:
    """The checkout's ``HEAD`` (``None`` outside a git checkout)."""
    done = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(LIMITS), help="targets, comma-separated")
    parser.add_argument("--work", default="targets_work", help="caches, outputs and logs")
    parser.add_argument("--out", default=None, help="the record as JSON")
    parser.add_argument("--no-gauge", action="store_true", help="skip the compile yardstick")
    args = parser.parse_args(argv)
    names = [n for n in args.only.split(",") if n]
    unknown = [n for n in names if n not in LIMITS]
    if unknown or not names:
        parser.exit(2, f"targets: --only: expected names of {', '.join(LIMITS)}, got {names}\n")
    if args.out:
        try:
            fileio.check_writable(args.out)
        except InputError as e:
            parser.exit(2, f"targets: --out: {e}\n")
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    work = os.path.abspath(args.work)
    os.makedirs(work, exist_ok=True)
    cli = shutil.which("excavator-jax") or "excavator-jax"
    record: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": _commit(repo),
        "cores": os.cpu_count(),
        "targets": {},
    }
    if not args.no_gauge:
        gauge = os.path.join(work, "gauge.json")
        argv_g = [sys.executable, "-m", "experiments.compile_pieces", "--rounds", "1"]
        env = dict(os.environ, EXCAVATOR_JAX_CACHE="off")
        run_process(argv_g + ["--out", gauge], repo, env, os.path.join(work, "gauge.log"))
        record["gauge"] = _read_json(gauge).get("pieces")
    measures = {
        "quick": lambda: measure_reproduce(work, "quick", cli),
        "reproduce": lambda: measure_reproduce(work, "reproduce", cli),
        "bench": lambda: measure_bench(work, cli, repo),
        "irl_lhs": lambda: measure_irl_lhs(work, repo),
        "tests": lambda: measure_tests(work, repo),
    }
    for name in names:
        done = record["targets"][name] = measures[name]()
        figure = "-" if done["figure_s"] is None else f"{done['figure_s']:.1f} s"
        print(f"{name:10s} {figure:>10s}  (≤ {LIMITS[name]:.0f} s)  {done['status']}", flush=True)
        if args.out:  # after every target: a sitting cut short keeps what it measured
            fileio.write_json(args.out, record)
    return 0 if all(e["status"] == "met" for e in record["targets"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
