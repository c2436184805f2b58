"""NUTS by counts: effective samples per gradient evaluation, BlackJAX (the library's sampler)
and NumPyro, on the bench's log densities, at several target acceptances.

``excavator-jax bench --only nuts`` times both samplers; on a shared machine a tenth of a second
moves its ratio by a tenth. This script counts instead, so any machine gives the same figures
for the same seeds: for each density, sampler and setting, over ``--seeds`` runs (4 chains x
(200 warm-up + 1,000 draws), the bench's sizes and starts):

* the gradient evaluations of the warm-up's NUTS iterations and of the draws (leapfrog steps
  times the integrator's gradients per step), and for the library's warm-up those of its mode
  search (L-BFGS's evaluations, counted by a callback; its one Hessian is not counted);
* the smallest bulk ESS over the coordinates, and ESS per 1,000 gradient evaluations;
* the draws' mean acceptance statistic (what the step-size adaptation targets), their
  divergences, and the largest R-hat.

Densities: ``fit`` (the reproduce protocol's 40 expert demonstrations, ``eta`` sampled: the
bench's ``nuts_fit``), ``synthetic`` (the bench's ``nuts``), and ``weak`` (4 synthetic episodes of
30 decisions and a lopsided θ: a wide posterior, shaped by the prior, where a long step diverges).
Needs NumPyro (``pip install -e ".[bench]"``).

    python -m experiments.nuts_gradients [--densities fit,synthetic,weak] [--seeds 8]
        [--targets 0.8,0.65] [--integrators velocity_verlet,mclachlan] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from excavator_jax.irl import inference
from excavator_jax.irl.inference.warmup import find_mode
from excavator_jax.studies.bench import nuts as bench

#: The ``weak`` density's synthetic data: few decisions, one module far from the other.
WEAK = {"episodes": 4, "steps": 30, "r": (0.9, 0.1), "gamma": (0.3, 0.95)}


def density(name: str, config: bench.NutsConfig):
    """``(design, starts)`` of density ``name``, as the bench builds them."""
    if name == "fit":
        return bench.fit_density(config)
    return bench.synthetic_density(replace(config, **WEAK) if name == "weak" else config)


def mode_search_evaluations(logdensity, starts, steps: int) -> int:
    """Evaluations of ``logdensity`` in the library's mode search from every start."""
    calls = []

    def counted(position):
        jax.debug.callback(lambda: calls.append(1))
        return logdensity(position)

    search = jax.jit(lambda p: find_mode(counted, p, steps)[0])
    chains = jax.tree.leaves(starts)[0].shape[0]
    for start in [jax.tree.map(lambda x, c=c: x[c], starts) for c in range(chains)]:
        jax.block_until_ready(search(start))
    return len(calls)


def _row(ess, warmup, draws, accept, divergent, rhat, extra=0) -> dict:
    gradients = warmup + draws + extra
    return {
        "ess": ess,
        "gradients": gradients,
        "warmup_gradients": warmup + extra,
        "draw_gradients": draws,
        "ess_per_1k_gradients": 1000 * ess / gradients,
        "acceptance": accept,
        "divergences": divergent,
        "rhat_max": rhat,
    }


def blackjax_runs(design, starts, config, target, integrator, seeds) -> list[dict]:
    logdensity = inference.log_posterior_fn(None)
    settings = {"target_acceptance": target, "integrator": integrator}
    sampler = inference.build_sampler(
        logdensity, starts, design, warmup=config.warmup, samples=config.samples, **settings
    )
    mode_steps = inference.NUTSConfig().mode_steps
    search = mode_search_evaluations(lambda p: logdensity(p, design), starts, mode_steps)
    rows = []
    for seed in seeds:
        trace = inference.run_sampler(sampler, jax.random.key(seed), starts, design)
        per_step = trace.gradients_per_step
        rows.append(
            _row(
                bench.min_ess(trace.position),
                int(np.sum(trace.warmup_steps)) * per_step,
                int(np.sum(trace.num_integration_steps)) * per_step,
                float(np.mean(trace.acceptance_rate)),
                int(np.sum(trace.is_divergent)),
                bench.max_rhat(trace.position),
                extra=search,
            )
        )
    return rows


def numpyro_runs(design, starts, config, target, seeds) -> list[dict]:
    logdensity = inference.log_posterior_fn(None)
    run = bench.make_numpyro_nuts(
        lambda p: logdensity(p, design), config.warmup, config.samples, target, statistics=True
    )
    rows = []
    for seed in seeds:
        keys = jax.random.split(jax.random.key(seed), config.chains)
        draws, stats = jax.block_until_ready(run(keys, starts))
        steps = np.asarray(stats["num_steps"])
        rows.append(
            _row(
                bench.min_ess(draws),
                int(steps[:, : config.warmup].sum()),
                int(steps[:, config.warmup :].sum()),
                float(np.mean(stats["accept_prob"])),
                int(np.sum(stats["diverging"])),
                bench.max_rhat(draws),
            )
        )
    return rows


def summary(rows: list[dict]) -> dict:
    """Medians over the seeds; divergences summed, R-hat its largest, ESS per gradient's
    smallest beside its median."""
    out = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    out["divergences"] = int(sum(r["divergences"] for r in rows))
    out["rhat_max"] = max(r["rhat_max"] for r in rows)
    out["ess_per_1k_gradients_min"] = min(r["ess_per_1k_gradients"] for r in rows)
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--densities", default="fit,synthetic,weak")
    parser.add_argument("--seeds", type=int, default=8, help="runs per setting (seeds 1..N)")
    parser.add_argument("--targets", default="0.8,0.65", help="target acceptances, both samplers")
    parser.add_argument(
        "--integrators", default="velocity_verlet,mclachlan", help="the library's integrators"
    )
    parser.add_argument("--json", default=None, help="also write the record to this file")
    args = parser.parse_args(argv)
    bench.require_numpyro()
    config = bench.NutsConfig()
    seeds = range(1, args.seeds + 1)
    targets = [float(t) for t in args.targets.split(",")]
    record = {"seeds": list(seeds), "warmup": config.warmup, "samples": config.samples}
    for name in args.densities.split(","):
        design, starts = density(name, config)
        record[name] = {
            "parameters": int(ravel_pytree(jax.tree.map(lambda x: x[0], starts))[0].size)
        }
        for target in targets:
            for integrator in args.integrators.split(","):
                key = f"blackjax {integrator} target {target}"
                rows = blackjax_runs(design, starts, config, target, integrator, seeds)
                record[name][key] = summary(rows)
                print(name, key, json.dumps(record[name][key]), flush=True)
            key = f"numpyro target {target}"
            record[name][key] = summary(numpyro_runs(design, starts, config, target, seeds))
            print(name, key, json.dumps(record[name][key]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(record, f, indent=2)
    return record


if __name__ == "__main__":
    main()
