"""The added modules' bar: greedy agents under the ``no_obstacles`` mask, fitted to the operator.

A first, smaller version of the added modules' target: from the human-like operator's
demonstrations of the paper's 40 training scenarios (``paper_split(0)``, 3 styles, seed 0), fit
(NUTS, η sampled) the paper's 2 modules and the reward with the added modules (joint_limits,
body, progress), and evaluate the fitted agents (θ = the posterior mean) under the
``no_obstacles`` mask (the rock and the rover are the agent's to avoid), greedy and sampled:

* ``--split validation``: 200 LHS scenarios of seed 7, where designs are chosen (the module set,
  the lookahead step of the spatial distances);
* ``--split heldout``: the first ``--n`` (1,000) LHS scenarios of seed 1 (the reproduce run's
  further LHS set), for the figures reported; nothing is chosen on it.

Each agent is a module set and a lookahead step of the spatial distances (``8``: the end of the
lookahead, the library's default); ``path`` and ``path_target`` read the dump area's path
distance (``irl.path``), and ``--contact-margin`` sets the lookahead's margin for every agent.
The target: >= 95 % success with <= 1 % collisions, greedy.

Run from the repository root::

    python -m experiments.modules_bar --split validation [--steps 8,2,1] [--json out.json]
    python -m experiments.modules_bar --split heldout --steps 8,2 [--n 1000] [--draws 16]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

import excavator_jax as ex
from excavator_jax.agents import modular
from excavator_jax.irl import inference
from excavator_jax.irl.features import LookaheadConfig
from excavator_jax.irl.modules import modules_by_name
from excavator_jax.runs import evaluation
from excavator_jax.studies.study.record import HUMAN_MODULE_SETS
from experiments.human_bar import BarConfig, cached_demos, fit, load

#: The agents: the study's module sets fitted to the operator (``study_record.HUMAN_MODULE_SETS``),
#: named here ``paper``, ``added`` and ``added-<module>`` (the added set without one module).
AGENTS: dict[str, str] = {
    (agent.removeprefix("human_irl").removeprefix("_") or "paper"): ",".join(names)
    for agent, names in HUMAN_MODULE_SETS.items()
}
#: The dump area's path distance (``irl.path``) in place of the straight one: the obstacle
#: module and ``path_placement``, and the same with the paper's target module beside it.
AGENTS.update(
    path="obstacle_avoidance,path_placement",
    path_target="obstacle_avoidance,targeted_placement,path_placement",
)


@dataclasses.dataclass(frozen=True)
class ModulesBarConfig:
    """What to fit and evaluate."""

    split: str = "validation"
    n: int = 1000
    n_validation: int = 200
    validation_seed: int = 7
    heldout_seed: int = 1
    steps: tuple[int, ...] = (8, 2)
    agents: tuple[str, ...] = ("paper", "added")
    decodings: tuple[str, ...] = ("greedy", "sample")
    mask: str = "no_obstacles"
    styles: int = 3
    seed: int = 0
    draws: int = 0
    draw_episodes: int = 200
    contact_margin: float = 0.0


def _brief(summary: dict) -> dict:
    keys = ("n_episodes", "success_rate", "success_ci95", "collision_rate", "timeout_rate")
    out = {k: summary[k] for k in keys}
    out["median_decisions"] = summary["decisions"]["median"]
    out["collisions_with"] = summary["collisions_with"]
    return out


def greedy_over_draws(env, result, modules, lookahead, scenarios, config) -> dict:
    """Greedy success of ``config.draws`` posterior draws (evenly thinned), each on every scenario.

    The posterior mean is one point of a wide posterior; this is how much the greedy agent's
    success moves across it. Episode ``j`` plays scenario ``j // S`` with draw ``j % S``.
    """
    draws = inference.thin_draws(
        {k: np.asarray(v) for k, v in result.samples.items()}, config.draws
    )
    agent = modular.irl_policy(env, draws, modules, decoding="greedy", lookahead_config=lookahead)
    tiled = jax.tree.map(lambda x: np.repeat(np.asarray(x), config.draws, axis=0), scenarios)
    _, results = evaluation.evaluate(
        agent, tiled, config.seed, env=env, progress=False, mask=config.mask
    )
    rates = results.success.reshape(len(scenarios), config.draws).mean(0)
    collisions = results.collided.reshape(len(scenarios), config.draws).mean(0)
    return {
        "draws": config.draws,
        "episodes": len(scenarios),
        "success": {
            "mean": float(rates.mean()),
            "min": float(rates.min()),
            "max": float(rates.max()),
        },
        "collision_mean": float(collisions.mean()),
    }


def make_run(config: ModulesBarConfig, cache: str | None = None):
    """``run() -> dict``: each agent's fit and evaluation."""
    bar = BarConfig(styles=config.styles, seed=config.seed)

    def run() -> dict:
        env = ex.make_env()
        train = ex.paper_split(0)[0]
        if config.split == "heldout":
            scenarios = ex.sample_scenarios(config.n, seed=config.heldout_seed)
        else:
            scenarios = ex.sample_scenarios(config.n_validation, seed=config.validation_seed)
        demos = cached_demos("human", env, train, config.seed, config.styles, cache, "train40")
        out = {"config": dataclasses.asdict(config), "load_start": load(), "agents": {}}
        out["demos"] = {"episodes": len(demos), "success": float(demos.success.mean())}
        for step in config.steps:
            lookahead = LookaheadConfig(
                spatial_step=None if step == 8 else step, contact_margin=config.contact_margin
            )
            for label in config.agents:
                modules = modules_by_name(AGENTS[label])
                t0 = time.perf_counter()
                result, record = fit(demos, modules, bar, env, lookahead)
                row = {
                    "modules": [m.name for m in modules],
                    "spatial_step": step,
                    "params": record["params"],
                    "rhat_max": record["diagnostics"]["rhat_max"],
                    "fit_s": time.perf_counter() - t0,
                }
                for decoding in config.decodings:
                    agent = modular.irl_policy(
                        env, result.theta, modules, decoding=decoding, lookahead_config=lookahead
                    )
                    t0 = time.perf_counter()
                    summary, _ = evaluation.evaluate(
                        agent, scenarios, config.seed, env=env, progress=False, mask=config.mask
                    )
                    row[decoding] = dict(_brief(summary), wall_s=time.perf_counter() - t0)
                    print(
                        f"{label}@{step} {decoding}: success {summary['success_rate']:.1%}, "
                        f"collisions {summary['collision_rate']:.1%}, timeouts "
                        f"{summary['timeout_rate']:.1%}",
                        flush=True,
                    )
                if config.draws:
                    row["greedy_over_draws"] = greedy_over_draws(
                        env, result, modules, lookahead, scenarios[: config.draw_episodes], config
                    )
                out["agents"][f"{label}@{step}"] = row
        out["load_end"] = load()
        return out

    return run


def main() -> None:
    ints = lambda text: tuple(int(k) for k in text.split(","))
    words = lambda text: tuple(text.split(","))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=("validation", "heldout"), default="validation")
    parser.add_argument("--n", type=int, default=ModulesBarConfig.n, help="held-out episodes")
    parser.add_argument("--steps", type=ints, default=ModulesBarConfig.steps)
    parser.add_argument(
        "--agents", type=words, default=ModulesBarConfig.agents, help=f"of {list(AGENTS)}"
    )
    parser.add_argument("--decodings", type=words, default=ModulesBarConfig.decodings)
    parser.add_argument(
        "--draws", type=int, default=0, help="also the greedy success of S posterior draws"
    )
    parser.add_argument("--contact-margin", type=float, default=0.0, help="the lookahead's, metres")
    parser.add_argument("--cache", default=None, help="folder to keep the demonstrations in")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args()
    config = ModulesBarConfig(
        split=args.split,
        n=args.n,
        steps=args.steps,
        agents=args.agents,
        decodings=args.decodings,
        draws=args.draws,
        contact_margin=args.contact_margin,
    )
    out = make_run(config, args.cache)()
    text = json.dumps(out, indent=2)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    else:
        print(text)


if __name__ == "__main__":
    main()
