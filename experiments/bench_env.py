"""Environment throughput: batched decisions per second and compile time of jit(vmap(step)).

Random masked policy, 1,024 episodes, after compile; median of repeated runs. Also times the
pieces of one decision (MJX physics alone, the action mask, the scenario sampler) so that the
cost of each is visible, and the scenario sampler (10,000 scenarios).

    python experiments/bench_env.py [--episodes 1024] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import excavator_jax as ex
from excavator_jax.sim.scene import mjx
from excavator_jax.studies.bench.env_steps import make_random_step, prepare_batched


def time_batched(fn, states, episodes: int, repeats: int) -> dict:
    """``{"per_s", "compile_s"}`` of ``jit(vmap(fn))(states, keys)``: episodes per second.

    Compiled ahead of time and run once before the ``repeats`` timed runs (median).
    """
    run, compile_s = prepare_batched(fn, states, episodes)
    runs = [run() for _ in range(repeats)]
    return {"per_s": episodes / float(np.median(runs)), "compile_s": compile_s}


def make_bench(episodes: int, repeats: int):
    env = ex.make_env()
    scenarios = ex.sample_scenarios(episodes, seed=0)

    def physics(state, key):
        data = env.physics_data(state.data.replace(ctrl=jnp.zeros(3)))
        for _ in range(env.substeps):
            data = mjx.step(env.scene.physics_mjx_model, data)
        return data

    def mask(state, key):
        return env._allowed(
            state.data.qpos, state.scenario, state.heights, state.flatness, state.t, state.checked
        )

    def timed(fn, states, label):
        return {label: time_batched(fn, states, episodes, repeats)}

    def run():
        out = {"episodes": episodes, "repeats": repeats, "devices": str(jax.devices())}
        t0 = time.perf_counter()
        states = jax.jit(jax.vmap(env.reset))(scenarios)
        jax.block_until_ready(states)
        out["reset_first_call_s"] = time.perf_counter() - t0
        out.update(timed(make_random_step(env), states, "decisions"))
        out.update(timed(physics, states, "physics_only"))
        out.update(timed(mask, states, "mask_only"))
        sampler = []
        for r in range(3):
            t0 = time.perf_counter()
            ex.sample_scenarios(10_000, seed=100 + r)
            sampler.append(time.perf_counter() - t0)
        out["sample_10000_scenarios_s"] = {
            "first": sampler[0],
            "median_after": float(np.median(sampler[1:])),
        }
        return out

    return run


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(json.dumps(make_bench(args.episodes, args.repeats)(), indent=2))
