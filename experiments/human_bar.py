"""The human-like demonstrator's bar, and how far it is from the IRL model.

Rolls the human-like operator (``excavator_jax.agents.human``, ``K`` styles drawn from ``--seed``,
sampled decoding, the ``oracle`` mask) out on ``--n`` held-out LHS scenarios
(``sample_scenarios(n, seed=1)``: the reproduce run's further LHS set, never looked at while the
operator was designed; its settings were chosen on the paper's 40 training scenarios and on 100
validation scenarios of seed 7), the same operators as on the training scenarios, and reports:

* the bar: success >= 90 %, median episode <= 70 decisions;
* how often it takes the IRL model's own best action: the paper's 2-module model fitted (NUTS)
  to its demonstrations of the 40 training scenarios, its ``argmax Q`` over the allowed actions
  at every held-out state, against the action the operator took (and the same for the expert,
  fitted to its own demonstrations, with ``--expert``); chance is the mean of 1 / allowed;
* its run lengths: decisions one action is held, switches per decision, the share of no-ops.

Run from the repository root::

    python -m experiments.human_bar [--n 200] [--styles 3] [--expert] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax.numpy as jnp
import numpy as np

import excavator_jax as ex
from excavator_jax.agents import expert, human
from excavator_jax.irl import likelihood
from excavator_jax.irl.features import features_of_demos
from excavator_jax.irl.modules import default_modules
from excavator_jax.runs import demos as demos_lib
from excavator_jax.runs import fitting


@dataclasses.dataclass(frozen=True)
class BarConfig:
    """What to roll out and fit."""

    n: int = 200
    lhs_seed: int = 1
    styles: int = 3
    seed: int = 0
    chunk: int = 64
    chains: int = 4
    warmup: int = 500
    samples: int = 1000
    success_bar: float = 0.90
    median_bar: float = 70.0


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def demonstrate(name: str, env, scenarios, seed: int, styles: int, chunk: int):
    """Demonstrations of ``name`` (``"human"`` or ``"expert"``) from ``styles`` styles."""
    demonstrator = human.HUMAN if name == "human" else expert.EXPERT
    return demos_lib.collect_styled_demos(
        demonstrator, env, scenarios, seed, styles=styles, chunk_size=chunk, progress=False
    )


def cached_demos(name: str, env, scenarios, seed: int, styles: int, cache: str | None, tag: str):
    """:func:`demonstrate`, kept in ``cache/{name}_{tag}_s{seed}_k{styles}.npz`` when given."""
    if cache is None:
        return demonstrate(name, env, scenarios, seed, styles, 64)
    path = os.path.join(cache, f"{name}_{tag}_s{seed}_k{styles}.npz")
    if not os.path.exists(path):
        os.makedirs(cache, exist_ok=True)
        demos_lib.save_demos(path, demonstrate(name, env, scenarios, seed, styles, 64))
    return demos_lib.load_demos(path)


def fit(demos, modules, config: BarConfig, env=None, lookahead=None):
    """The NUTS fit of ``modules`` to ``demos`` (η sampled, as ``reproduce`` fits)."""
    return fitting.fit_demos(
        demos,
        modules,
        env=env,
        lookahead=lookahead,
        chains=config.chains,
        warmup=config.warmup,
        samples=config.samples,
        seed=config.seed,
        sample_eta=True,
        progress=False,
    )


def best_actions(dataset, theta, modules) -> np.ndarray:
    """``(E, T)`` the model's ``argmax Q`` over the allowed actions at every state."""
    dist = likelihood.pair_distances(
        modules, jnp.asarray(dataset.spatial), jnp.asarray(dataset.temporal)
    )
    unit = jnp.asarray([m.unit_reward for m in modules], jnp.float32)
    r, gamma = (jnp.asarray(theta[k], jnp.float32) for k in ("r", "gamma"))
    q = likelihood.q_values(r, jnp.log(gamma), dist, likelihood.pair_owners(modules), unit)
    return np.asarray(jnp.argmax(likelihood.masked_logits(q, jnp.asarray(dataset.allowed)), -1))


def agreement(dataset, theta, modules) -> dict:
    """Share of demonstrated actions that are the model's best, and chance (mean 1 / allowed)."""
    valid = np.asarray(dataset.valid)
    same = best_actions(dataset, theta, modules) == np.asarray(dataset.actions)
    allowed = np.asarray(dataset.allowed).sum(-1)
    return {
        "argmax_agreement": float(same[valid].mean()),
        "chance": float((1.0 / allowed)[valid].mean()),
    }


def run_lengths(demos) -> dict:
    """Decisions each action is held (a run: consecutive equal actions), over every episode."""
    runs, moving, switches, noop = [], [], 0, 0
    for actions, n in zip(demos.actions, demos.lengths):
        a = actions[:n]
        cuts = np.flatnonzero(np.diff(a)) + 1
        starts = np.concatenate([[0], cuts])
        lengths = np.diff(np.concatenate([starts, [n]]))
        runs += lengths.tolist()
        moving += lengths[a[starts] != ex.NOOP].tolist()
        switches += cuts.size
        noop += int(np.sum(a == ex.NOOP))
    runs, moving = np.asarray(runs), np.asarray(moving)
    total = int(np.sum(demos.lengths))
    return {
        "mean": float(runs.mean()),
        "median": float(np.median(runs)),
        "p90": float(np.percentile(runs, 90)),
        "moving_mean": float(moving.mean()),
        "moving_median": float(np.median(moving)),
        "switches_per_decision": switches / total,
        "noop_share": noop / total,
    }


def outcome(demos) -> dict:
    decisions = np.asarray(demos.lengths)
    return {
        "episodes": len(demos),
        "success": float(demos.success.mean()),
        "collision": float(demos.collided.mean()),
        "timeout": float(np.mean(~demos.success & ~demos.collided)),
        "median_decisions": float(np.median(decisions)),
        "median_decisions_success": float(np.median(decisions[demos.success])),
        "mean_path_length_success_m": float(demos.path_length[demos.success].mean()),
    }


def make_run(config: BarConfig, compare_expert: bool = False):
    """``run() -> dict``: the bar and the distance from the model, for the human (and expert)."""

    def one(name: str, env, train, lhs) -> dict:
        t0 = time.perf_counter()
        demos_train = demonstrate(name, env, train, config.seed, config.styles, config.chunk)
        t_train = time.perf_counter() - t0
        result, record = fit(demos_train, default_modules(), config, env)
        t0 = time.perf_counter()
        demos_lhs = demonstrate(name, env, lhs, config.seed, config.styles, config.chunk)
        t_lhs = time.perf_counter() - t0
        out = {
            "train40": outcome(demos_train),
            "lhs": outcome(demos_lhs),
            "fit_on_train40": {
                "params": record["params"],
                "rhat_max": record["diagnostics"]["rhat_max"],
            },
            "irl_argmax": agreement(
                features_of_demos(demos_lhs, env), result.theta, default_modules()
            ),
            "run_lengths": run_lengths(demos_lhs),
            "wall_s": {"train40_with_compile": t_train, "lhs": t_lhs},
        }
        out["lhs"]["meets_bar"] = bool(
            out["lhs"]["success"] >= config.success_bar
            and out["lhs"]["median_decisions"] <= config.median_bar
        )
        return out

    def run() -> dict:
        env = ex.make_env()
        train = ex.paper_split(0)[0]
        lhs = ex.sample_scenarios(config.n, seed=config.lhs_seed)
        out = {"config": dataclasses.asdict(config), "load_start": load()}
        out["styles"] = [
            dataclasses.asdict(s) for s in human.human_styles(config.styles, config.seed)
        ]
        out["human"] = one("human", env, train, lhs)
        if compare_expert:
            out["expert"] = one("expert", env, train, lhs)
        out["load_end"] = load()
        return out

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=BarConfig.n, help="held-out LHS scenarios")
    parser.add_argument("--styles", type=int, default=BarConfig.styles)
    parser.add_argument("--seed", type=int, default=BarConfig.seed)
    parser.add_argument("--expert", action="store_true", help="the same figures for the expert")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args()
    config = BarConfig(n=args.n, styles=args.styles, seed=args.seed)
    out = make_run(config, compare_expert=args.expert)()
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
