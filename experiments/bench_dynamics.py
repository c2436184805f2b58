"""What the lookahead through the dynamics costs on the hydraulic machine, beside the kinematic one.

In one process, on the hydraulic machine, alternating the two lookaheads so that the machine's
load moves both alike:

* **features** (with ``--demos``): ``features_of_demos`` of a demonstration set (e.g. 40 expert
  demonstrations recorded with ``--dynamics hydraulic``) under the kinematic and the dynamic
  rollout; the first call (with its compilation) and the median of ``--repeats`` calls after it;
* **evaluation**: two IRL agents, one with each lookahead, evaluated greedily on ``--n`` LHS
  scenarios of seed 1 in pools of ``--slots`` slots, ``--repeats`` times each (the first
  compiles): seconds, and their success rates. The agents are those of two fits of the
  demonstrations (``--fit-kinematic``, ``--fit-dynamic``: ``excavator-jax fit`` with
  ``--lookahead kinematic`` and ``dynamic``), or without fits both act with one stated θ
  (:data:`THETA`), so that only the lookahead differs.

The figures are the dynamic side's time over the kinematic side's (issue 45's targets: ≤ 4× for
the features, ≤ 3× for the evaluation), and the evaluation's per decision taken (the agents'
episodes differ in length). Run from the repository root::

    python -m experiments.bench_dynamics [--demos D.npz] [--fit-kinematic K.json
        --fit-dynamic Y.json] [--n 1000] [--repeats 3] [--slots 256]
"""

from __future__ import annotations

import argparse
import json
import time

#: θ of both agents when no fits are given (the bench's synthetic θ: ``NutsConfig``'s).
THETA = {"r": (0.3, 0.7), "gamma": (0.6, 0.8), "eta": 0.1}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", default=None, help="time the features of these (skipped)")
    parser.add_argument("--fit-kinematic", default=None)
    parser.add_argument("--fit-dynamic", default=None)
    parser.add_argument("--n", type=int, default=1000, help="evaluation episodes (1000)")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls of each (3)")
    parser.add_argument("--slots", type=int, default=None, help="the pool's slots (the default)")
    args = parser.parse_args(argv)
    if (args.fit_kinematic is None) != (args.fit_dynamic is None):
        parser.error("give both --fit-kinematic and --fit-dynamic, or neither")

    import jax
    import jax.numpy as jnp
    import numpy as np

    from excavator_jax.agents.modular import irl_policy
    from excavator_jax.irl.features import LookaheadConfig, features_of_demos
    from excavator_jax.runs import artefacts, demos, evaluation
    from excavator_jax.runs.pool import SLOTS
    from excavator_jax.sim.config import EnvConfig
    from excavator_jax.sim.env import make_env
    from excavator_jax.sim.scenarios import sample_scenarios

    env = make_env(EnvConfig(dynamics="hydraulic"))
    sides = ("kinematic", "dynamic")
    configs = {r: LookaheadConfig(rollout=r) for r in sides}
    out = {"slots": args.slots or SLOTS, "evaluation": {}}
    if args.demos is not None:
        recorded = demos.load_demos(args.demos)
        times = {r: [] for r in sides}
        for _ in range(args.repeats + 1):
            for r in sides:
                start = time.perf_counter()
                jax.block_until_ready(features_of_demos(recorded, env, configs[r]).spatial)
                times[r].append(time.perf_counter() - start)
        out["decisions"] = int(np.sum(recorded.valid))
        out["features_s"] = {
            r: {"first": times[r][0], "median": float(np.median(times[r][1:]))} for r in sides
        }
        f = out["features_s"]
        out["features_ratio"] = f["dynamic"]["median"] / f["kinematic"]["median"]

    scenarios = sample_scenarios(args.n, 1)
    if args.fit_kinematic is not None:
        fits = {"kinematic": args.fit_kinematic, "dynamic": args.fit_dynamic}
        agents = {
            r: artefacts.irl_agent(artefacts.load_fit(p), env, decoding="greedy")
            for r, p in fits.items()
        }
    else:
        theta = {k: jnp.asarray(v, jnp.float32) for k, v in THETA.items()}
        out["theta"] = THETA
        agents = {
            r: irl_policy(env, theta, decoding="greedy", lookahead_config=configs[r]) for r in sides
        }
    slots = {} if args.slots is None else {"slots": args.slots}
    runs = {r: [] for r in sides}
    rates, decisions = {}, {}
    for _ in range(args.repeats):
        for r in sides:
            start = time.perf_counter()
            summary, results = evaluation.evaluate(
                agents[r], scenarios, 0, env=env, progress=False, **slots
            )
            runs[r].append(time.perf_counter() - start)
            rates[r] = summary["success_rate"]
            decisions[r] = int(np.sum(results.decisions))
    for r in sides:
        later = runs[r][1:] or runs[r]
        out["evaluation"][r] = {
            "first_s": runs[r][0],
            "median_s": float(np.median(later)),
            "success_rate": rates[r],
            "decisions": decisions[r],
        }
    e = out["evaluation"]
    out["evaluation_ratio"] = e["dynamic"]["median_s"] / e["kinematic"]["median_s"]
    # The dynamic agent's episodes may be longer (more timeouts): its cost per decision.
    per = {r: e[r]["median_s"] / e[r]["decisions"] for r in sides}
    out["evaluation_ratio_per_decision"] = per["dynamic"] / per["kinematic"]
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
