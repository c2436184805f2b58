"""The bucket's load, recovered from demonstrations alone, through the lookahead's dynamics.

A fit with the dynamic lookahead on the hydraulic machine (``excavator-jax fit --lookahead
dynamic``, ``--fit``) gives an IRL agent that plans through ``mjx.step``. That agent demonstrates
on ``--episodes`` LHS scenarios of ``--seed`` whose payload is set to each true value
(``--payloads``), sampling its actions. From those demonstrations alone (joint angles, rates,
actions, masks) and the fit's θ, the log-likelihood of the payload is computed
(``scene_likelihood.make_scene_log_likelihood`` with ``payload_kg`` one value for every episode):

* **sweep**: over ``hydraulics.PAYLOAD_RANGE_KG`` in ``--step`` kilograms; its argmax;
* **gradient**: ascent on ``log L`` from the range's middle with ``jax.grad`` through the
  dynamics (optax's Adam on the payload in tonnes, ``--iterations`` steps).

Each is reported with its error against the true payload. Run from the repository root::

    python -m experiments.payload_recovery --fit fit_dynamic.json [--payloads 800,1300,1800]
"""

from __future__ import annotations

import argparse
import json


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fit", required=True, help="a fit with --lookahead dynamic")
    parser.add_argument("--payloads", default="800,1300,1800", help="true payloads, kg")
    parser.add_argument("--episodes", type=int, default=40, help="demonstrated episodes (40)")
    parser.add_argument("--seed", type=int, default=0, help="the scenarios' LHS seed (0)")
    parser.add_argument("--step", type=float, default=50.0, help="the sweep's step, kg (50)")
    parser.add_argument("--iterations", type=int, default=60, help="gradient steps (60)")
    args = parser.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    from excavator_jax.irl import scene_likelihood
    from excavator_jax.runs import artefacts, demos
    from excavator_jax.sim.config import EnvConfig
    from excavator_jax.sim.env import make_env
    from excavator_jax.sim.hydraulics import PAYLOAD_RANGE_KG
    from excavator_jax.sim.scenarios import sample_scenarios

    env = make_env(EnvConfig(dynamics="hydraulic"))
    fit = artefacts.load_fit(args.fit)
    if fit.lookahead.rollout != "dynamic":
        parser.error(f"--fit: {args.fit} was fitted with the {fit.lookahead.rollout} lookahead")
    agent = artefacts.irl_agent(fit, env, decoding="sample")
    base = sample_scenarios(args.episodes, args.seed)
    grid = np.arange(PAYLOAD_RANGE_KG[0], PAYLOAD_RANGE_KG[1] + 1e-6, args.step)
    theta = {k: np.asarray(v) for k, v in fit.theta.items()}
    out = {"fit": args.fit, "episodes": args.episodes, "seed": args.seed, "runs": []}
    every = jnp.ones(len(base), jnp.float32)  # one payload for every episode
    for true in (float(p) for p in args.payloads.split(",")):
        scenarios = base.replace(payload_kg=np.full(len(base), true, np.float32))
        recorded = demos.collect_demos(agent, scenarios, args.seed, env=env, progress=False)
        f = scene_likelihood.make_scene_log_likelihood(
            recorded, theta, fit.modules, env=env, config=fit.lookahead
        )
        log_l = jax.jit(lambda kg, f=f: f({"payload_kg": kg * every}))
        sweep = np.array([float(log_l(jnp.float32(kg))) for kg in grid])
        loss = lambda tonnes, f=f: -f({"payload_kg": 1e3 * tonnes * every})
        value_and_grad = jax.jit(jax.value_and_grad(loss))
        tonnes = jnp.float32(sum(PAYLOAD_RANGE_KG) / 2e3)
        opt = optax.adam(0.05)
        state = opt.init(tonnes)
        for _ in range(args.iterations):
            _, g = value_and_grad(tonnes)
            updates, state = opt.update(g, state)
            tonnes = jnp.clip(optax.apply_updates(tonnes, updates), 0.3, 3.0)
        best = float(grid[int(np.argmax(sweep))])
        fitted = 1e3 * float(tonnes)
        out["runs"].append(
            {
                "true_kg": true,
                "success_rate": float(np.mean(recorded.success)),
                "decisions": int(np.sum(recorded.valid)),
                "sweep_argmax_kg": best,
                "sweep_error_kg": best - true,
                "gradient_kg": fitted,
                "gradient_error_kg": fitted - true,
                "log_l_sweep": {f"{kg:.0f}": float(v) for kg, v in zip(grid, sweep, strict=True)},
            }
        )
        print(json.dumps({k: v for k, v in out["runs"][-1].items() if k != "log_l_sweep"}))
    return out


if __name__ == "__main__":
    result = main()
    print(json.dumps(result, indent=2))
