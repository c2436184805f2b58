"""XLA compiler options against compile time and runtime, on the library's two hot programs.

Compiles each program twice in one process, with XLA's defaults and with ``--options`` (by
default ``xla_cpu_use_fusion_emitters=false``: the CPU backend's older elemental emitters for
loop fusions instead of its MLIR fusion emitters), then times the two executables in turn,
``--rounds`` rounds, and reports each one's compile seconds, median runtime and the per-round
runtime ratios (options / default), and whether their outputs agree:

* ``pool``: one chunk of the greedy IRL agent (the bench's θ, horizon 8) on ``--episodes`` LHS
  episodes, the pool program ``evaluation.evaluate`` runs
  (``rollout.run_pool_from_starts``, from the queue's start states);
* ``env``: one decision of a uniformly random allowed action on ``--episodes`` episodes,
  ``jit(vmap(env.step))`` as ``bench``'s ``env`` comparison runs it.

With one JAX CPU device per core, as the command line sets up. No persistent cache (both
programs are compiled here).

    python -m experiments.bench_compile_options [--episodes 1024] [--rounds 7] [--out J.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from excavator_jax.apps.cli import _use_host_cores


def _parse_options(text: str) -> dict:
    out = {}
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        low = value.strip().lower()
        out[name.strip()] = {"true": True, "false": False}.get(low, value.strip())
    return out


def _interleaved(a, b, rounds: int) -> dict:
    """Both callables timed in turn, ``rounds`` times; medians and per-round ratios b / a."""
    ta, tb = [], []
    for _ in range(rounds):
        for f, ts in ((a, ta), (b, tb)):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
    return {
        "default_s": statistics.median(ta),
        "options_s": statistics.median(tb),
        "ratios": [round(y / x, 3) for x, y in zip(ta, tb)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1024)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--options", default="xla_cpu_use_fusion_emitters=false")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    _use_host_cores()
    import jax
    import numpy as np

    from excavator_jax.agents.modular import irl_policy
    from excavator_jax.runs import rollout
    from excavator_jax.runs.rollout import ChunkRunner
    from excavator_jax.sim.env import default_env
    from excavator_jax.sim.scenarios import sample_scenarios
    from excavator_jax.studies.bench.config import THETA
    from excavator_jax.studies.bench.env_steps import make_random_step
    from experiments.compile_pieces import pool_from_starts_call

    options = _parse_options(args.options)
    env = default_env()
    scenarios = sample_scenarios(args.episodes, 0)
    report = {"options": options, "episodes": args.episodes, "devices": jax.device_count()}

    # The pool: the arguments ChunkRunner passes the policy's pool program for its first chunk.
    policy = irl_policy(env, THETA, greedy=True)
    captured, static = pool_from_starts_call(ChunkRunner(env, policy, scenarios, 0, args.episodes))
    # The chunk above compiled the default program; cleared, it is compiled again below.
    jax.clear_caches()
    lowered = rollout.run_pool_from_starts.lower(*captured, **static)
    inputs = captured  # the static keyword arguments are part of the program

    def compile_both(lowered):
        t0 = time.perf_counter()
        default = lowered.compile()
        t1 = time.perf_counter()
        chosen = lowered.compile(compiler_options=options)
        t2 = time.perf_counter()
        return default, chosen, {"default_s": t1 - t0, "options_s": t2 - t1}

    default, chosen, compile_s = compile_both(lowered)
    run = lambda exe: jax.block_until_ready(exe(*inputs))
    same = jax.tree.map(lambda x, y: bool(np.array_equal(x, y)), run(default)[0], run(chosen)[0])
    report["pool"] = {
        "compile": compile_s,
        "run": _interleaved(lambda: run(default), lambda: run(chosen), args.rounds),
        "outcomes_equal": all(jax.tree.leaves(same)),
    }
    print("pool", report["pool"], flush=True)

    # The environment's decision.
    states = jax.jit(jax.vmap(env.reset))(sample_scenarios(args.episodes, 1))
    step = jax.jit(jax.vmap(make_random_step(env)))
    keys = jax.random.split(jax.random.key(0), args.episodes)
    default, chosen, compile_s = compile_both(step.lower(states, keys))
    run = lambda exe: jax.block_until_ready(exe(states, keys))
    same = jax.tree.map(lambda x, y: bool(np.array_equal(x, y)), run(default), run(chosen))
    report["env"] = {
        "compile": compile_s,
        "run": _interleaved(lambda: run(default), lambda: run(chosen), args.rounds * 3),
        "outputs_equal": all(jax.tree.leaves(same)),
    }
    print("env", report["env"], flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
