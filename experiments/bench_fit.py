"""Benchmark: the fit of the reproduce protocol's 40 expert demonstrations, stage by stage.

The demonstrations (``paper_split(seed)``'s 40 training scenarios, 3 expert styles, as
``excavator-jax reproduce`` records them) are recorded once and cached in ``--cache``. Then, in
one process, for the library's fit (``fitting.fit_demos``: features, then ``inference.fit_nuts``
with its defaults: eta sampled, contrast coordinates, Laplace warm-up of 200, dense metric) and
for the previous sampler on the same features (logit coordinates, BlackJAX's window adaptation of
500 iterations, diagonal metric), ``--repeats`` fits with different seeds, each timed by stage
(features, compile, warm-up, draws), with the sampler's work (gradients, leapfrog steps per draw,
tree depth) and the results (R-hat max, bulk ESS min, divergences, posterior means and 90 %
intervals). Medians over the repeats after the first (which pays the compilation, or loads it
from JAX's cache) are reported with the load average.

Run from the repository root::

    python -m experiments.bench_fit [--cache DIR] [--repeats 4] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

from excavator_jax.agents import expert
from excavator_jax.core.cache import enable_compilation_cache
from excavator_jax.irl import inference
from excavator_jax.irl.features import LookaheadConfig, features_of_demos
from excavator_jax.runs import demos as demos_lib
from excavator_jax.runs import fitting
from excavator_jax.sim.env import default_env
from excavator_jax.sim.scenarios import paper_split

#: The previous sampler's settings, for the comparison.
PREVIOUS = dict(coordinates="logit", adaptation="window", dense_mass=False, warmup=500)


def expert_demos(cache: str, seed: int = 0):
    """The protocol's 40 expert demonstrations, recorded once into ``cache``."""
    path = os.path.join(cache, f"expert_demos_seed{seed}.npz")
    if not os.path.exists(path):
        os.makedirs(cache, exist_ok=True)
        train, _ = paper_split(seed)
        recorded = demos_lib.collect_styled_demos(
            expert.EXPERT, default_env(), train, seed, styles=3
        )
        demos_lib.save_demos(path, recorded)
    return demos_lib.load_demos(path)


def _row(result) -> dict:
    d, t = result.diagnostics, result.timing
    return {
        **{k: round(float(v), 3) for k, v in t.items()},
        "gradients": d["gradients"],
        "steps_per_draw": round(d["steps_per_draw"], 2),
        "tree_depth_max": d["tree_depth_max"],
        "rhat_max": round(d["rhat_max"], 4),
        "ess_bulk_min": round(d["ess_bulk_min"]),
        "divergences": d["divergences"],
        "posterior": {
            name: {s: np.round(v[s], 4).tolist() for s in ("mean", "q05", "q95")}
            for name, v in result.summary.items()
        },
    }


def _medians(rows: list[dict]) -> dict:
    later = rows[1:] or rows
    keys = [k for k, v in later[0].items() if isinstance(v, (int, float))]
    return {k: statistics.median(r[k] for r in later) for k in keys}


def run(cache: str, repeats: int, seed: int = 0) -> dict:
    enable_compilation_cache()
    recorded = expert_demos(cache, seed)
    env = default_env()
    out = {"load_average_start": list(os.getloadavg()), "timesteps": int(recorded.valid.sum())}
    library, previous = [], []
    for r in range(repeats):
        result, _ = fitting.fit_demos(recorded, env=env, seed=seed + r, progress=False)
        library.append(_row(result))
        print("library ", library[-1])
    t0 = time.perf_counter()
    dataset = features_of_demos(recorded, env, LookaheadConfig())
    features_s = time.perf_counter() - t0
    for r in range(repeats):
        result = inference.fit_nuts(dataset, seed=seed + r, progress=False, **PREVIOUS)
        previous.append(_row(dict_features(result, features_s)))
        print("previous", previous[-1])
    out.update(
        library={"runs": library, "median": _medians(library)},
        previous={"settings": PREVIOUS, "runs": previous, "median": _medians(previous)},
        load_average_end=list(os.getloadavg()),
    )
    lib, prev = out["library"]["median"], out["previous"]["median"]
    out["speed_up"] = {k: prev[k] / lib[k] for k in ("sampling", "total", "gradients")}
    return out


def dict_features(result, features_s: float):
    """``result`` with the features stage timed as the library's run times it."""
    timing = dict(result.timing, features=features_s)
    timing["total"] = timing["total"] + features_s
    return result._replace(timing=timing)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", default=os.path.join("results", "bench_fit"))
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    report = run(args.cache, args.repeats)
    summary = {k: v for k, v in report.items() if k not in ("library", "previous")}
    summary["library"] = report["library"]["median"]
    summary["previous"] = report["previous"]["median"]
    print(json.dumps(summary, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
