"""What resetting the queue in a program of its own saves: pools compiled fused and apart.

A pool that resets its whole queue (``vmap(env.reset)``) inside its own program compiles the reset
again for every policy. The library's ``rollout.run_pool`` runs the split form instead: a reset
program of its own, one per queue shape (``rollout.reset_queue``), serves every policy's pool,
each compiled from start states (``rollout.run_pool_from_starts``). Here the fused form is
``rollout.make_pool_rollout_fn`` (the reset and the pool in one program), and the pool from start
states is the same pool on :class:`StartsEnv`, the environment with a ``reset`` that returns the
start state it is given. This compiles, in one process with one JAX CPU device and no persistent cache, for each
``--agents`` policy on a queue of ``--episodes`` LHS episodes (``jax.clear_caches()`` and a new
lowering before each compilation, ``--rounds`` times, medians):

* ``fused``: the pool with the reset inside (``make_pool_rollout_fn``);
* ``reset``: ``vmap(env.reset)`` of the queue alone;
* ``from_starts``: the pool from the queue's start states;

and checks that the two forms give the same outcomes and trajectories bit for bit. A pool
whose queue size no other pool of the process shares gains nothing (``reset + from_starts``
against ``fused``); each further pool that shares the queue's reset saves ``fused -
from_starts``.

    python -m experiments.split_reset [--episodes 64] [--agents irl,expert,random] [--rounds 3]
"""

from __future__ import annotations

import argparse

from experiments.compile_pieces import (
    compile_seconds,
    medians,
    pool_call,
    report_start,
    write_report,
)

AGENTS = ("irl", "expert", "random")


class StartsEnv:
    """``env`` whose ``reset(state, mask)`` returns ``state``: a pool built on it takes the
    queue's start states where the library's takes its scenarios (and masks)."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        return getattr(self._env, name)

    def reset(self, state, mask=None):
        return state


def _agent(name: str, env):
    from excavator_jax.agents import expert
    from excavator_jax.agents.modular import irl_policy
    from excavator_jax.agents.policy import random_policy
    from excavator_jax.studies.bench.config import THETA

    if name == "irl":
        return irl_policy(env, THETA, greedy=True)
    if name == "expert":
        return expert.expert_policy(env)
    return random_policy()


def _same_bits(a, b) -> bool:
    import jax
    import numpy as np

    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))
    )


def measure(agent: str, episodes: int, rounds: int) -> dict:
    """Median compile seconds of the three programs for ``agent``, and whether they agree."""
    import jax

    from excavator_jax.runs import rollout
    from excavator_jax.sim.env import default_env
    from excavator_jax.sim.scenarios import sample_scenarios

    env = default_env()
    policy = _agent(agent, env)
    scenarios = sample_scenarios(episodes, 0)
    (params, queued, keys, contexts, masks, count), static = pool_call(
        rollout.ChunkRunner(env, policy, scenarios, 0, episodes, mesh=None)
    )
    parts = (env, policy.init_fn, policy.act_fn, static["slots"])
    fused = jax.jit(rollout.make_pool_rollout_fn(*parts, act_block=policy.act_block))
    reset = jax.jit(jax.vmap(env.reset))
    from_starts = jax.jit(
        rollout.make_pool_rollout_fn(StartsEnv(env), *parts[1:], act_block=policy.act_block)
    )
    starts = reset(queued, masks)
    lowerings = {
        "fused": lambda: fused.lower(params, queued, keys, contexts, count, masks),
        "reset": lambda: reset.lower(queued, masks),
        "from_starts": lambda: from_starts.lower(params, starts, keys, contexts, count),
    }
    times = {
        name: [compile_seconds(lower) for _ in range(rounds)] for name, lower in lowerings.items()
    }
    same = _same_bits(
        fused(params, queued, keys, contexts, count, masks),
        from_starts(params, starts, keys, contexts, count),
    )
    entry = {"same_bits": bool(same), **{name: medians(runs) for name, runs in times.items()}}
    entry["saved_per_further_pool_cpu_s"] = round(
        entry["fused"]["cpu_s"] - entry["from_starts"]["cpu_s"], 2
    )
    return entry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--agents", default=",".join(AGENTS))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    agents = args.agents.split(",")
    unknown = [a for a in agents if a not in AGENTS]
    if unknown:
        parser.error(f"--agents: expected names of {', '.join(AGENTS)}, got {unknown}")
    report = {**report_start(args.episodes, args.rounds), "agents": {}}
    for agent in agents:
        entry = report["agents"][agent] = measure(agent, args.episodes, args.rounds)
        cells = "  ".join(
            f"{name} {entry[name]['wall_s']:.1f} s ({entry[name]['cpu_s']:.1f} CPU)"
            for name in ("fused", "reset", "from_starts")
        )
        print(f"{agent:7s} {cells}  same bits: {entry['same_bits']}", flush=True)
    write_report(report, args.out)


if __name__ == "__main__":
    main()
