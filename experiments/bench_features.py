"""Lookahead features of a demonstration set: compile time and time after compile.

    python experiments/bench_features.py [--demos D.npz] [--repeats 5]

Without ``--demos``, 40 random-policy episodes on the paper's training scenarios (150 decisions
each: 6,000 timesteps × 7 actions, three times the expert's ~2,000).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from excavator_jax.agents.policy import random_policy
from excavator_jax.irl import features
from excavator_jax.runs import demos as demos_lib
from excavator_jax.sim.env import default_env
from excavator_jax.sim.scenarios import paper_split


def make_bench(demos_path: str | None, repeats: int):
    env = default_env()

    def run():
        if demos_path:
            recorded = demos_lib.load_demos(demos_path)
        else:
            recorded = demos_lib.collect_demos(
                random_policy(), paper_split(0)[0], 0, env=env, progress=False
            )
        t0 = time.perf_counter()
        features.features_of_demos(recorded, env)
        first = time.perf_counter() - t0
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            features.features_of_demos(recorded, env)
            runs.append(time.perf_counter() - t0)
        return {
            "episodes": len(recorded),
            "timesteps": int(recorded.valid.sum()),
            "first_call_s": first,
            "after_compile_median_s": float(np.median(runs)),
        }

    return run


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", default=None)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(json.dumps(make_bench(args.demos, args.repeats)(), indent=2))
