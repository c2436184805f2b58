"""The IRL agent on 10,000 LHS episodes: the figure behind the pipeline's speed target (≤ 40 s).

Times ``evaluation.evaluate`` of the reproduce protocol's fitted agent (θ = the fit's point
estimate, the reproduce protocol's 40 expert demonstrations, η sampled) on ``--episodes`` LHS
scenarios of seed 1 (the reproduce run's further LHS set), with one JAX CPU device per core as
the command line sets up, under both decodings (sampling is the agent's own). The first call, the
sampled agent on all the episodes, is timed with its compilation (``first_call_s``: from an empty
compilation cache when ``EXCAVATOR_JAX_CACHE`` names an empty folder and the fit is already in
``--work``, so that nothing but the evaluation is compiled; ``cache_entries_before`` says how
many programs the cache held); each decoding is then timed ``--repeats`` times and the
median reported, with the load average, since shared machines are noisy.

    python -m experiments.bench_irl_lhs [--episodes 10000] [--repeats 3] [--work DIR] [--out J.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from excavator_jax.apps.cli import _use_host_cores
from experiments.bench_draws import _fit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", default="bench_draws_work", help="where the fit is kept")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    _use_host_cores()
    import jax

    from excavator_jax.agents import modular
    from excavator_jax.core import cache, fileio
    from excavator_jax.irl import inference
    from excavator_jax.runs import evaluation
    from excavator_jax.sim.env import default_env
    from excavator_jax.sim.scenarios import sample_scenarios

    cache.enable_compilation_cache()  # as the command line does
    os.makedirs(args.work, exist_ok=True)
    fit_path = _fit(args.work, args.seed)
    theta, modules = inference.theta_from_json(fileio.read_json(fit_path, "fit"))
    env = default_env()
    scenarios = sample_scenarios(args.episodes, args.seed + 1)

    def run(decoding: str):
        policy = modular.irl_policy(env, theta, modules, decoding=decoding)
        return evaluation.evaluate(policy, scenarios, args.seed, env=env, progress=False)[0]

    folder = cache.cache_dir()
    entries = len(os.listdir(folder)) if folder and os.path.isdir(folder) else 0
    load = os.getloadavg()
    t0 = time.perf_counter()
    first = run("sample")
    out = {
        "episodes": args.episodes,
        "devices": len(jax.devices()),
        "first_call_s": round(time.perf_counter() - t0, 2),
        "first_call_success_rate": first["success_rate"],
        "cache_entries_before": entries,
        "load_average_start": load,
    }
    for decoding in ("sample", "greedy"):
        times, summary = [], None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            summary = run(decoding)
            times.append(time.perf_counter() - t0)
        out[decoding] = {
            "median_s": round(statistics.median(times), 2),
            "runs_s": [round(t, 2) for t in times],
            "success_rate": summary["success_rate"],
            "timeout_rate": summary["timeout_rate"],
        }
    out["load_average_end"] = os.getloadavg()
    print(json.dumps(out, indent=2))
    if args.out:
        fileio.write_json(args.out, out)


if __name__ == "__main__":
    main()
