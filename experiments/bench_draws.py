"""Posterior-predictive evaluation against a single θ: the cost of carrying θ as data.

``excavator-jax evaluate --policy irl:FIT.json --draws 64`` runs 64 posterior draws on each of
1,000 LHS scenarios: 64,000 episode runs in one compiled program (``predictive.evaluate_draws``).
This script times it against 64,000 episodes of a single θ (the fit's point estimate: the same
1,000 scenarios, each run 64 times with its own key), both in this process, with one JAX CPU
device per core as the command line sets up, after a warm-up call of each that compiles the
rollout. The ratio (draws / single θ) is the overhead of θ as per-episode data; the target
is at most 1.3.

The fit comes from the reproduce protocol (the paper split's 40 training scenarios, expert
demonstrations from 3 styles, NUTS with η sampled), computed once and kept in ``--work``.

    python experiments/bench_draws.py [--draws 64] [--episodes 1000] [--work DIR] [--out J.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

from excavator_jax.apps.cli import _use_host_cores


def _fit(work: str, seed: int) -> str:
    """The reproduce protocol's fit (with its draws file), computed once into ``work``."""
    from excavator_jax.agents import expert
    from excavator_jax.irl import inference
    from excavator_jax.runs import fitting
    from excavator_jax.runs.demos import collect_styled_demos
    from excavator_jax.sim.env import default_env
    from excavator_jax.sim.scenarios import paper_split

    path = os.path.join(work, "fit.json")
    if not os.path.exists(path):
        env = default_env()
        train, _ = paper_split(seed)
        demos = collect_styled_demos(expert.EXPERT, env, train, seed, styles=3)
        result, record = fitting.fit_demos(demos, env=env, seed=seed, sample_eta=True)
        inference.write_fit(path, result, record)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", default="bench_draws_work")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    _use_host_cores()
    import jax
    import numpy as np

    from excavator_jax.core import fileio
    from excavator_jax.runs import artefacts, evaluation, predictive
    from excavator_jax.sim.env import default_env
    from excavator_jax.sim.scenarios import sample_scenarios

    os.makedirs(args.work, exist_ok=True)
    fit_path = _fit(args.work, args.seed)
    fit = artefacts.load_fit(fit_path)
    modules, draws = fit.modules, artefacts.load_fit(fit_path, draws=args.draws).theta
    env = default_env()
    scenarios = sample_scenarios(args.episodes, args.seed + 1)
    tiled = scenarios[np.repeat(np.arange(args.episodes), args.draws)]

    def run_draws(sc, d):
        return predictive.evaluate_draws(env, d, sc, args.seed, modules, progress=False)[0]

    def run_single(sc):
        policy = artefacts.irl_agent(fit, env)
        return evaluation.evaluate(policy, sc, args.seed, env=env, progress=False)[0]

    # Warm-up: compile both (the same rollout program, so the second compiles nothing).
    small = {k: v[:2] for k, v in draws.items()}
    t0 = time.perf_counter()
    run_draws(scenarios[:64], small)
    run_single(scenarios[:128])
    warm = time.perf_counter() - t0

    t0 = time.perf_counter()
    with_draws = run_draws(scenarios, draws)
    t_draws = time.perf_counter() - t0
    t0 = time.perf_counter()
    single = run_single(tiled)
    t_single = time.perf_counter() - t0
    out = {
        "runs": args.episodes * args.draws,
        "devices": len(jax.devices()),
        "warmup_s": round(warm, 2),
        "draws_s": round(t_draws, 2),
        "single_theta_s": round(t_single, 2),
        "ratio": round(t_draws / t_single, 3),
        "draws_success": with_draws["draws"]["success_rate"],
        "single_theta_success": single["success_rate"],
        "load_average": os.getloadavg(),
    }
    print(json.dumps(out, indent=2))
    if args.out:
        fileio.write_json(args.out, out)


if __name__ == "__main__":
    main()
