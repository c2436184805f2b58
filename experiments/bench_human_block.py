"""The human-like operator's pool time by ``act_block`` (``human.ACT_BLOCK``).

One device, a pool of 64 slots and a queue of 64 (the quick study's), for a full queue of 64
episodes and for 8 (the study's demonstrations); the first call (compilation included) and the
median of ``--repeats`` calls after it. Every block size runs in its own process, compilation
cache off::

    python -m experiments.bench_human_block --blocks none,4,8,16
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time


def measure(block: str, episodes: tuple[int, ...], repeats: int) -> dict:
    import jax
    import numpy as np

    jax.config.update("jax_enable_compilation_cache", False)
    import excavator_jax as ex
    from excavator_jax import human, rollout
    from excavator_jax.env import default_env

    env = default_env()
    size = None if block == "none" else int(block)
    policy = human.styled_human_policy(env, human.human_styles(2, 0))._replace(act_block=size)
    out = {}
    for n in episodes:
        runner = rollout.ChunkRunner(
            env, policy, ex.sample_scenarios(n, seed=2), 3, 64, mesh=None, queue=64, slots=64
        )
        t = time.perf_counter()
        first, _ = runner(0)
        first_s = time.perf_counter() - t
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            again, _ = runner(0)
            runs.append(time.perf_counter() - t)
        assert np.array_equal(first.t, again.t)
        out[str(n)] = {
            "first_call_s": round(first_s, 3),
            "median_s": round(float(np.median(runs)), 3),
            "decisions": int(first.t.sum()),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blocks", default="none,8", help="comma-separated act_block values")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--one", help=argparse.SUPPRESS)  # a single block size, in this process
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(measure(args.one, (64, 8), args.repeats)))
        return
    record = {}
    for block in args.blocks.split(","):
        cmd = [sys.executable, "-m", "experiments.bench_human_block", "--one", block]
        cmd += ["--repeats", str(args.repeats)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=True)
        record[block] = json.loads(done.stdout.strip().splitlines()[-1])
        print(block, record[block], flush=True)
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
