"""Parameter recovery: are the NUTS posteriors calibrated on demonstrations from known θ?

For ``thetas`` parameter sets drawn from the prior (r ~ Dirichlet, γ ~ Beta, η fixed), the IRL
policy with that θ demonstrates ``episodes`` LHS scenarios in the environment; the lookahead
features of its demonstrations are computed and NUTS fits θ back. Reported: how often the 90 %
intervals cover the truth (near 90 % when calibrated), the error of the posterior means, R̂,
ESS and divergences. θ is data of the episode pool (``rollout.ChunkRunner``, the IRL agent's
per-episode context), so one compiled program serves every θ: that of every small IRL evaluation.

    python experiments/parameter_recovery.py [--thetas 20] [--episodes 40] [--out recovery.json]

``make_recovery(config)`` is also used, at small sizes, by the test suite.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.agents.modular import irl_policy
from excavator_jax.core.keys import episode_keys
from excavator_jax.irl import features, inference
from excavator_jax.irl.dataset import FeatureDataset
from excavator_jax.irl.modules import default_modules
from excavator_jax.runs import evaluation
from excavator_jax.runs.rollout import ChunkRunner
from excavator_jax.sim.env import default_env
from excavator_jax.sim.scenarios import sample_scenarios


@dataclasses.dataclass(frozen=True)
class RecoveryConfig:
    thetas: int = 20
    episodes: int = 40
    chains: int = 4
    warmup: int = 500
    samples: int = 1000
    seed: int = 0
    interval: float = 0.90


def make_recovery(config: RecoveryConfig):
    env = default_env()
    modules = default_modules()
    prior = inference.Prior()
    scenarios = sample_scenarios(config.episodes, seed=config.seed + 1000)

    def demonstrate(r, gamma, keys):
        theta = {"r": r, "gamma": gamma, "eta": np.float32(prior.eta)}
        policy = irl_policy(env, theta)
        chunk = evaluation.CHUNK_SIZE  # one queue for the set, as evaluate runs it
        runner = ChunkRunner(env, policy, scenarios, config.seed, chunk, keys=keys)
        return runner(0)[1]

    features_fn = jax.jit(features.make_features_fn(env))

    def draw_theta(rng):
        r = rng.dirichlet(np.full(len(modules), prior.alpha))
        gamma = rng.beta(prior.gamma_a, prior.gamma_b, size=len(modules))
        return r.astype(np.float32), gamma.astype(np.float32)

    def one(i, rng):
        r, gamma = draw_theta(rng)
        traj = demonstrate(r, gamma, episode_keys(config.seed + i, config.episodes))
        num_t = traj.action.shape[1]
        t = jnp.broadcast_to(jnp.arange(num_t, dtype=jnp.int32), traj.action.shape)
        spatial, temporal = features_fn(traj.qpos, t, scenarios)
        data = FeatureDataset(
            *(np.asarray(x) for x in (spatial, temporal, traj.allowed, traj.action, traj.active))
        )
        fit = inference.fit_nuts(
            data,
            modules,
            chains=config.chains,
            warmup=config.warmup,
            samples=config.samples,
            seed=config.seed + i,
            progress=False,
            sample_eta=False,  # demonstrated with eta fixed at the prior's; see calibrate for eta
        )
        lo_q, hi_q = (1 - config.interval) / 2, 1 - (1 - config.interval) / 2
        truth = {"r": r, "gamma": gamma}
        out = {"truth": {k: v.tolist() for k, v in truth.items()}, "covered": {}, "abs_error": {}}
        for name, value in truth.items():
            draws = np.asarray(fit.samples[name]).reshape(-1, len(modules))
            lo, hi = np.quantile(draws, [lo_q, hi_q], axis=0)
            # r lies on the simplex: its last component is determined by the others.
            comps = range(len(modules) - 1) if name == "r" else range(len(modules))
            for c in comps:
                out["covered"][f"{name}[{c}]"] = bool(lo[c] <= value[c] <= hi[c])
                out["abs_error"][f"{name}[{c}]"] = float(abs(draws[:, c].mean() - value[c]))
        out["diagnostics"] = {
            k: float(fit.diagnostics[k])
            for k in ("rhat_max", "ess_bulk_min", "divergences", "acceptance")
        }
        out["timesteps"] = int(np.asarray(traj.active).sum())
        return out

    def run():
        rng = np.random.default_rng(config.seed)
        start = time.perf_counter()
        rows = [one(i, rng) for i in range(config.thetas)]
        names = list(rows[0]["covered"])
        return {
            "config": dataclasses.asdict(config),
            "coverage": {n: float(np.mean([row["covered"][n] for row in rows])) for n in names},
            "coverage_all": float(np.mean([v for row in rows for v in row["covered"].values()])),
            "mean_abs_error": {
                n: float(np.mean([row["abs_error"][n] for row in rows])) for n in names
            },
            "rhat_max": max(row["diagnostics"]["rhat_max"] for row in rows),
            "divergences_max": max(row["diagnostics"]["divergences"] for row in rows),
            "rows": rows,
            "wall_s": time.perf_counter() - start,
        }

    return run


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--thetas", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--warmup", type=int, default=500)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--out", default=None)
    a = parser.parse_args()
    cfg = RecoveryConfig(a.thetas, a.episodes, a.chains, a.warmup, a.samples)
    result = make_recovery(cfg)()
    text = json.dumps(result, indent=2)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
    summary = {k: v for k, v in result.items() if k != "rows"}
    print(json.dumps(summary, indent=2))
