"""The fast tier's share of the test suite's CPU, both measured in one sitting.

Runs the fast tier (``python -m pytest tests -m "not slow"``) and the full line (``python -m
pytest tests``) in this checkout, one after the other, ``--rounds`` times with the order
alternating, each as a process of its own with a new, empty ``EXCAVATOR_JAX_CACHE`` (as a fresh
clone's CI starts). For each it records the wall and CPU seconds (user + system of pytest and
its workers), the load before and after and pytest's exit status; the share is the median of the
tier's CPU over the median of the full line's. Issue 46's target: at most 0.2.

    python -m experiments.tier_share [--rounds 1] [--work DIR] [--out S.json] [-- PYTEST ARGS]

Arguments after ``--`` go to both pytest runs (``-p experiments.compile_log`` with
``COMPILE_LOG`` set, say). The exit status is 0 when both passed in every round and the share is
within the target, 1 otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import statistics
import subprocess
import sys
import tempfile

from excavator_jax.core import fileio
from experiments.targets import Run, empty_cache_env, run_process

TARGET = 0.2
LINES = {"tier": ["tests", "-m", "not slow"], "full": ["tests"]}


def order(rounds: int) -> list[str]:
    """The runs of a sitting: ``tier, full``, then ``full, tier``, and so on."""
    names = []
    for r in range(rounds):
        names += ["tier", "full"] if r % 2 == 0 else ["full", "tier"]
    return names


def share(runs: dict[str, list[Run]]) -> dict:
    """The tier's median CPU over the full line's, and whether every run passed."""
    cpu = {name: statistics.median(r.user_s + r.sys_s for r in rs) for name, rs in runs.items()}
    passed = all(r.rc == 0 for rs in runs.values() for r in rs)
    value = cpu["tier"] / cpu["full"]
    return {
        "tier_cpu_s": round(cpu["tier"], 1),
        "full_cpu_s": round(cpu["full"], 1),
        "share": round(value, 4),
        "target": TARGET,
        "passed": passed,
        "status": "met" if passed and value <= TARGET else "missed",
    }


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--work", help="folder of the runs' caches and logs (a new one if unset)")
    parser.add_argument("--out", help="write the record here (JSON)")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    work = args.work or tempfile.mkdtemp(prefix="tier_share_")
    os.makedirs(work, exist_ok=True)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
    ).stdout.strip()
    runs: dict[str, list[Run]] = {"tier": [], "full": []}
    for i, name in enumerate(order(args.rounds)):
        command = [sys.executable, "-m", "pytest", *LINES[name], *extra]
        log = os.path.join(work, f"{name}_{i}.log")
        run = run_process(command, root, empty_cache_env(work, f"{name}_{i}"), log)
        print(f"{name}: {run.user_s + run.sys_s:.0f} CPU-s, {run.wall_s:.0f} s, exit {run.rc}")
        runs[name].append(run)
    record = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": commit,
        **share(runs),
        "runs": {name: [dataclasses.asdict(r) for r in rs] for name, rs in runs.items()},
    }
    print(json.dumps({k: v for k, v in record.items() if k != "runs"}, indent=1))
    if args.out:
        fileio.write_json(args.out, record)
    return 0 if record["status"] == "met" else 1


if __name__ == "__main__":
    raise SystemExit(main())
