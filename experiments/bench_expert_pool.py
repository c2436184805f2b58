"""The expert in the episode pool: ``reproduce``'s 1,060 expert runs as one call, twice.

The first call compiles (or loads from the compilation cache) and runs, the second only runs.
One CPU device per core, 256 slots, LHS scenarios of seed 1, every other run greedy (as
``reproduce`` mixes both decodings). Prints seconds, the success rate and the decisions taken,
so that two versions of the library can be compared on the same runs.

    python experiments/bench_expert_pool.py [--runs 1060]
"""

from __future__ import annotations

import argparse
import time

from excavator_jax.core.devices import use_host_cores


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1060)
    args = p.parse_args(argv)
    use_host_cores()
    import numpy as np

    import excavator_jax as ex
    from excavator_jax.agents import expert
    from excavator_jax.runs import evaluation
    from excavator_jax.sim.env import default_env

    env = default_env()
    n = args.runs
    scenarios = ex.sample_scenarios(n, seed=1)
    greedy = np.arange(n) % 2 == 0
    policy = expert.expert_policy(env, [expert.ExpertStyle()] * n, episode_greedy=greedy)
    for call in ("first", "second"):
        t0 = time.perf_counter()
        res = evaluation.rollout_episodes(
            policy, scenarios, 0, env=env, chunk_size=n, slots=256, progress=False
        )
        seconds = time.perf_counter() - t0
        print(
            f"{call} call: {seconds:.1f} s, success {np.mean(res.success):.4f}, "
            f"decisions {int(np.sum(res.decisions))}",
            flush=True,
        )


if __name__ == "__main__":
    main()
