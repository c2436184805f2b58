"""Scaling over processes: ``evaluate`` and ``calibrate`` on 1 and 2 processes, one core each.

Each process is pinned to its own core (``taskset``) with one CPU device, so that one process
is the same machine share in both runs. Runs alternate (1, 2, 1, 2, ...) and each figure is the
median of ``--repeats``; the persistent compilation cache is warmed by a first, untimed run of
each command, so the figures time the work, not XLA.

    python -m experiments.scaling_processes --policy irl:fit.json --episodes 10000 \\
        --chunk-size 1000 --calibrate 20 --repeats 2 --out scaling.json

Writes ``scaling.json``: for each command the seconds of every run, the medians, the speedup
(1-process median / 2-process median) and the efficiency (speedup / 2), and the per-unit costs
(seconds per episode, per fit) that ``docs/performance.md`` projects to large runs.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _timed(argv: list[str], count: int, folder: str) -> float:
    """Seconds for ``excavator-jax ARGV`` on ``count`` processes, process ``i`` on core ``i``."""
    env = dict(os.environ, EXCAVATOR_JAX_CPU_DEVICES="1")
    flags = []
    if count > 1:
        flags = ["--coordinator", f"127.0.0.1:{_port()}", "--num-processes", str(count)]
    start = time.perf_counter()
    procs = []
    for i in range(count):
        ids = ["--process-id", str(i)] if count > 1 else []
        command = ["taskset", "-c", str(i), sys.executable, "-m", "excavator_jax"]
        procs.append(
            subprocess.Popen(
                [*command, *argv, *flags, *ids],
                cwd=folder,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    for p in procs:
        _, err = p.communicate()
        if p.returncode:
            raise SystemExit(f"{' '.join(argv)} on {count} processes failed:\n{err}")
    return time.perf_counter() - start


def _measure(name: str, argv: list[str], repeats: int, folder: str) -> dict:
    _timed(argv, 1, folder)  # warms the compilation cache: the timed runs load its programs
    _timed(argv, 2, folder)
    seconds = {1: [], 2: []}
    for r in range(repeats):
        for count in (1, 2):
            seconds[count].append(round(_timed(argv, count, folder), 2))
            print(f"{name}: repeat {r + 1}, {count} process(es): {seconds[count][-1]} s")
    one, two = (statistics.median(seconds[c]) for c in (1, 2))
    return {
        "argv": argv,
        "seconds": {str(c): v for c, v in seconds.items()},
        "median_s": {"1": one, "2": two},
        "speedup": round(one / two, 3),
        "efficiency": round(one / two / 2, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="expert", help="the policy evaluate runs")
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--chunk-size", type=int, default=1000)
    parser.add_argument("--calibrate", type=int, default=20, help="calibrate --n (0: skip)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", default="scaling.json")
    args = parser.parse_args()
    record = {"load_average_before": list(os.getloadavg()), "cores": os.cpu_count()}
    with tempfile.TemporaryDirectory() as folder:
        scenarios = os.path.join(folder, "s.npz")
        subprocess.run(
            [sys.executable, "-m", "excavator_jax", "scenarios", "--n", str(args.episodes)]
            + ["--seed", "1", "--out", scenarios],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        evaluate = ["evaluate", "--policy", args.policy, "--scenarios", scenarios]
        evaluate += ["--out", "e.json", "--chunk-size", str(args.chunk_size)]
        record["evaluate"] = _measure("evaluate", evaluate, args.repeats, folder)
        record["evaluate"]["per_episode_s"] = record["evaluate"]["median_s"]["1"] / args.episodes
        if args.calibrate:
            calibrate = ["calibrate", "--n", str(args.calibrate), "--out", "c.json"]
            record["calibrate"] = _measure("calibrate", calibrate, args.repeats, folder)
            one = record["calibrate"]["median_s"]["1"]
            record["calibrate"]["per_fit_s"] = one / args.calibrate
    record["load_average_after"] = list(os.getloadavg())
    with open(args.out, "w") as f:
        json.dump(record, f, indent=2)
    print(json.dumps({k: v for k, v in record.items() if isinstance(v, dict)}, indent=2))


if __name__ == "__main__":
    main()
