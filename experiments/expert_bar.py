"""The expert's bar: success, collisions, timeouts and episode lengths of its demonstrations.

Rolls the expert (``excavator_jax.agents.expert``) out with the library's rollout (``rollout.run_chunks``:
a queue of episodes through a pool of parallel slots, one jitted call per chunk), on the paper's
40 training scenarios (``paper_split(0)[0]``) and on ``--n`` further LHS scenarios (``sample_scenarios(n, seed=1)``).
The bar: success >= 95 % and a median episode of <= 60 decisions. The wall time of the 40 is
measured after compilation.

Run from the repository root::

    python -m experiments.expert_bar [--n 1000] [--chunk 40] [--json out.json]

The planner's sizes can be varied (``--horizon 16 --switch-steps 2,5,10 --mutations 32`` is the
larger planner the default was compared with).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import asdict, dataclass

import jax
import numpy as np

import excavator_jax as ex
from excavator_jax.agents.expert import ExpertConfig, ExpertStyle, expert_policy
from excavator_jax.runs.rollout import run_chunks
from excavator_jax.sim import collision


@dataclass(frozen=True)
class BarConfig:
    """What to roll out."""

    n: int = 1000
    chunk: int = 40
    seed: int = 0
    lhs_seed: int = 1
    success_bar: float = 0.95
    median_bar: float = 60.0


def summarise(final: ex.State) -> dict:
    """Outcome rates and lengths of finished episodes (host numpy)."""
    success = np.asarray(final.success)
    collided_with = np.asarray(final.collided_with)
    t = np.asarray(final.t)
    length = np.asarray(final.path_length)
    return {
        "episodes": int(success.size),
        "success": float(success.mean()),
        "collision": float(np.asarray(final.collided).mean()),
        "collided_with": {
            name: float(collided_with[:, i].mean()) for i, name in enumerate(collision.COLLIDERS)
        },
        "timeout": float(np.asarray(final.timed_out).mean()),
        "median_decisions": float(np.median(t)),
        "median_decisions_success": float(np.median(t[success])) if success.any() else None,
        "mean_path_length_m": float(length.mean()),
        "mean_path_length_success_m": float(length[success].mean()) if success.any() else None,
        "failures": [int(i) for i in np.flatnonzero(~success)],
    }


def make_run(
    config: BarConfig, style: ExpertStyle | None = None, expert: ExpertConfig | None = None
):
    """``run() -> dict``: the bar's figures on the 40 training scenarios and on ``n`` LHS ones."""
    style = ExpertStyle() if style is None else style
    expert = ExpertConfig() if expert is None else expert
    env = ex.make_env()
    policy = expert_policy(env, [style], expert)

    def roll(scenarios, seed):
        finals = [
            jax.tree.map(np.asarray, final)
            for _, _, final, _ in run_chunks(env, policy, scenarios, seed, config.chunk, False)
        ]
        return jax.tree.map(lambda *xs: np.concatenate(xs), *finals)

    def run() -> dict:
        train = ex.paper_split(0)[0]
        t0 = time.perf_counter()
        roll(train, config.seed)  # compiles the chunk's rollout
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        final = roll(train, config.seed)
        wall_40 = time.perf_counter() - t0
        out = {
            "config": asdict(config),
            "style": {k: float(v) for k, v in asdict(style).items()},
            "expert": asdict(expert),
            "compile_and_first_run_s": compile_s,
            "train40": {**summarise(final), "wall_s_after_compile": wall_40},
        }
        if config.n:
            lhs = ex.sample_scenarios(config.n, seed=config.lhs_seed)
            t0 = time.perf_counter()
            final = roll(lhs, config.seed + 1)
            out["lhs"] = {**summarise(final), "wall_s": time.perf_counter() - t0}
        for name in ("train40", "lhs"):
            if name in out:
                part = out[name]
                part["meets_bar"] = bool(
                    part["success"] >= config.success_bar
                    and part["median_decisions"] <= config.median_bar
                )
        return out

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=BarConfig.n, help="further LHS scenarios")
    parser.add_argument("--chunk", type=int, default=BarConfig.chunk, help="episodes per vmap")
    parser.add_argument("--seed", type=int, default=BarConfig.seed)
    parser.add_argument("--json", default=None, help="write the figures to this file")
    default = ExpertConfig()
    parser.add_argument("--horizon", type=int, default=default.horizon, help="plan decisions")
    parser.add_argument(
        "--switch-steps",
        type=lambda text: tuple(int(k) for k in text.split(",")),
        default=default.switch_steps,
        help="switch points of the structured plans, e.g. 2,5,10",
    )
    parser.add_argument("--mutations", type=int, default=default.num_mutations)
    parser.add_argument("--random", type=int, default=default.num_random)
    args = parser.parse_args()
    config = BarConfig(n=args.n, chunk=args.chunk, seed=args.seed)
    expert = dataclasses.replace(
        default,
        horizon=args.horizon,
        switch_steps=args.switch_steps,
        num_mutations=args.mutations,
        num_random=args.random,
    )
    out = make_run(config, expert=expert)()
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
