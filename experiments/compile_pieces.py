"""Where a pool program's compilation goes: its pieces compiled alone, fresh, wall and CPU time.

Every episode pool (``rollout.run_pool``) is the queue's reset and a pool program that holds the
environment's step, the policy's act and the pool's own loop. This compiles, in one process with one JAX CPU device (no sharding)
and no persistent cache, each piece on its own and then whole pools, ``--rounds`` times
(``jax.clear_caches()`` and a new lowering before each compilation, so none is served from
memory), and reports for each the median wall seconds of ``Lowered.compile()`` and the process's
CPU seconds over it (XLA's CPU backend generates code on several threads, so a compilation alone
takes less wall time than CPU time; the test suite's two workers, one per core, get no second
core for it):

* ``mjx_step``: one physics step of the arm (``mjx.step`` on ``scene.physics_mjx_model``);
* ``env_reset``, ``env_step``: ``vmap(env.reset)``, ``vmap(env.step)``;
* ``act_irl``, ``act_expert``: the policies' acts over the batch (``policy.vmap_act``);
* ``queue_reset``: ``rollout.reset_queue`` of the queue, the reset program every policy's pool
  of that queue shares;
* ``pool_random``, ``pool_irl``, ``pool_expert``: the policies' pool programs ``ChunkRunner``
  runs for a set of ``--episodes`` (a queue of at least ``MIN_SLOTS``), from the queue's start
  states (``rollout.run_pool_from_starts``).

    python -m experiments.compile_pieces [--episodes 64] [--rounds 3] [--out J.json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import resource
import statistics
import time


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def compile_seconds(lower) -> tuple[float, float]:
    """``(wall, cpu)`` seconds of compiling ``lower()``'s program afresh."""
    import jax

    jax.clear_caches()
    lowered = lower()
    cpu, wall = _cpu_s(), time.perf_counter()
    lowered.compile()
    return time.perf_counter() - wall, _cpu_s() - cpu


def report_start(episodes: int, rounds: int) -> dict:
    """The report's header (date, sizes, load average), once JAX's CPU backend has started and
    with the persistent cache off (unless ``EXCAVATOR_JAX_CACHE`` says otherwise)."""
    os.environ.setdefault("EXCAVATOR_JAX_CACHE", "off")
    load, date = list(os.getloadavg()), datetime.datetime.now(datetime.UTC)
    import jax
    import jax.numpy as jnp

    jax.jit(lambda x: x + 1).lower(jnp.ones(3)).compile()  # the backend's one-time start-up
    return {
        "date": date.isoformat(timespec="seconds"),
        "episodes": episodes,
        "rounds": rounds,
        "load_average_start": load,
    }


def medians(runs) -> dict:
    """``{"wall_s", "cpu_s"}``: the medians of ``(wall, cpu)`` pairs."""
    wall, cpu = zip(*runs)
    return {"wall_s": round(statistics.median(wall), 2), "cpu_s": round(statistics.median(cpu), 2)}


def write_report(report: dict, out: str | None) -> None:
    """``report`` as JSON to ``out`` (nothing without one)."""
    if out:
        with open(out, "w") as f:
            json.dump(report, f, indent=2)


def pool_call(runner) -> tuple[tuple, dict]:
    """``(args, kwargs)`` of the ``rollout.run_pool`` call a ``ChunkRunner``'s first chunk
    makes (run once here: that call compiles the program)."""
    from excavator_jax.runs import rollout

    seen = {}
    original = rollout.run_pool
    rollout.run_pool = lambda *a, **k: seen.update(args=a, kwargs=k) or original(*a, **k)
    try:
        runner(0)
    finally:
        rollout.run_pool = original
    return seen["args"], seen["kwargs"]


def pool_from_starts_call(runner) -> tuple[tuple, dict]:
    """``(args, kwargs)`` of the ``rollout.run_pool_from_starts`` call (the policy's pool, from
    the queue's start states) that a ``ChunkRunner``'s first chunk makes."""
    from excavator_jax.runs import rollout

    (params, scenarios, keys, contexts, masks, count), kwargs = pool_call(runner)
    starts = rollout.reset_queue(scenarios, masks, env=kwargs["env"], mesh=kwargs["mesh"])
    return (params, starts, keys, contexts, count), kwargs


def _pool_lowering(env, policy, scenarios):
    """``lower()`` of the policy's pool program ``ChunkRunner`` runs for its first chunk."""
    from excavator_jax.runs import rollout

    args, kwargs = pool_from_starts_call(
        rollout.ChunkRunner(env, policy, scenarios, 0, len(scenarios), mesh=None)
    )
    return lambda: rollout.run_pool_from_starts.lower(*args, **kwargs)


def _reset_lowering(env, scenarios):
    """``lower()`` of the queue reset ``ChunkRunner`` runs for its first chunk."""
    from excavator_jax.agents.policy import random_policy
    from excavator_jax.runs import rollout

    runner = rollout.ChunkRunner(env, random_policy(), scenarios, 0, len(scenarios), mesh=None)
    (_, queued, _, _, masks, _), kwargs = pool_call(runner)
    return lambda: rollout.reset_queue.lower(queued, masks, env=env, mesh=None)


def _act_lowering(policy, states, keys):
    import jax
    import jax.numpy as jnp

    from excavator_jax.agents.policy import vmap_act
    from excavator_jax.runs.rollout import _contexts_of

    contexts = _contexts_of(policy, jnp.arange(keys.shape[0]))
    init = jax.vmap(policy.init_fn, in_axes=(None, 0, 0, 0))
    carries = init(policy.weights, states, keys, contexts)
    act = vmap_act(policy.act_fn, policy.act_block)
    return lambda: jax.jit(act).lower(policy.weights, carries, states, keys)


def pieces(episodes: int) -> dict:
    """Name → ``lower()`` of each piece, on ``episodes`` LHS scenarios."""
    import jax
    import jax.numpy as jnp

    from excavator_jax.agents import expert
    from excavator_jax.agents.modular import irl_policy
    from excavator_jax.agents.policy import random_policy
    from excavator_jax.sim.env import default_env
    from excavator_jax.sim.scenarios import sample_scenarios
    from excavator_jax.sim.scene import mjx
    from excavator_jax.studies.bench.config import THETA

    env = default_env()
    scenarios = sample_scenarios(episodes, 0)
    batch = jax.tree.map(jnp.asarray, scenarios)
    states = jax.jit(jax.vmap(env.reset))(batch)
    keys = jax.random.split(jax.random.key(0), episodes)
    actions = jnp.zeros((episodes,), jnp.int32)
    model = env.scene.physics_mjx_model
    physics = jax.vmap(lambda s: mjx.step(model, env.physics_data(s.data)))
    irl = irl_policy(env, THETA, greedy=True)
    planner = expert.expert_policy(env)
    return {
        "mjx_step": lambda: jax.jit(physics).lower(states),
        "env_reset": lambda: jax.jit(jax.vmap(env.reset)).lower(batch),
        "env_step": lambda: jax.jit(jax.vmap(env.step)).lower(states, actions),
        "queue_reset": _reset_lowering(env, scenarios),
        "act_irl": _act_lowering(irl, states, keys),
        "act_expert": _act_lowering(planner, states, keys),
        "pool_random": _pool_lowering(env, random_policy(), scenarios),
        "pool_irl": _pool_lowering(env, irl, scenarios),
        "pool_expert": _pool_lowering(env, planner, scenarios),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    report = report_start(args.episodes, args.rounds)
    lowerings = pieces(args.episodes)
    times = {name: [] for name in lowerings}
    for _ in range(args.rounds):
        for name, lower in lowerings.items():
            times[name].append(compile_seconds(lower))
    report["pieces"] = {}
    for name, runs in times.items():
        entry = medians(runs)
        report["pieces"][name] = entry
        print(f"{name:12s} wall {entry['wall_s']:6.2f} s  cpu {entry['cpu_s']:6.2f} s", flush=True)
    write_report(report, args.out)


if __name__ == "__main__":
    main()
