"""The path distance's bar: its cost per scenario, and a greedy agent on the bare field.

The dump area's path distance (``irl.path``) is a field over the arm's joint space, computed once
per scenario. This script measures, on ``--n`` LHS scenarios of seed 1 (nothing is chosen on
them):

* **cost**: the fields of all the scenarios in one jitted call (``path.path_fields``), per
  scenario, on one device (one core); then, in one run with the command line's devices (one per
  core), the evaluation of the greedy IRL agent of the paper's two modules (θ of ``--fit``, or a
  fixed θ) and of the same agent with ``path_placement`` added at weight 0: the same decisions
  on the same episodes, plus computing and reading the fields; the added fraction is the
  median over ``--repeats`` interleaved pairs of runs of the second's time over the first's,
  minus one;
* **the bare field's agent**: all the weight on ``path_placement``, greedy: the allowed action
  whose pose after one decision has the smallest path distance. Under ``no_obstacles`` (the rock
  and the rover are the agent's to avoid) and ``oracle``: success, collisions by collider,
  timeouts, median decisions, the decisions taken off the field; and, for each collision, how
  far into its last decision it happened and the arm's clearance from that collider at the end
  of the decision before (``collisions``).

Run from the repository root::

    python -m experiments.path_bar [--n 500] [--fit FIT.json] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time

import numpy as np

#: θ of the paper's two modules when no fit is given (a fit's typical weights and discounts).
THETA = {"r": [0.3, 0.7], "gamma": [0.6, 0.9], "eta": 0.02}

#: The bare field's agent: greedy on ``gamma ** d``, which falls with the path distance ``d``.
BARE = {"r": [1.0], "gamma": [0.99], "eta": 1.0}


@dataclasses.dataclass(frozen=True)
class PathBarConfig:
    """What to measure."""

    n: int = 500
    lhs_seed: int = 1
    seed: int = 0
    masks: tuple[str, ...] = ("no_obstacles", "oracle")
    repeats: int = 3
    fit: str | None = None


def make_run(config: PathBarConfig):
    """``run() -> dict``: the cost figures and the bare agent's, as the module docstring says."""
    import jax

    from excavator_jax.agents import modular
    from excavator_jax.core import fileio
    from excavator_jax.irl import inference, path
    from excavator_jax.irl.modules import default_modules, modules_by_name
    from excavator_jax.runs import evaluation, rollout
    from excavator_jax.sim import collision
    from excavator_jax.sim.env import default_env, hold_action
    from excavator_jax.sim.scenarios import sample_scenarios

    env = default_env()
    scenarios = sample_scenarios(config.n, seed=config.lhs_seed)
    heights = jax.jit(jax.vmap(env.terrain_heights))(scenarios)
    fields_fn = jax.jit(lambda s, h: path.path_fields(env, s, h))  # on the default device
    read = jax.jit(jax.vmap(lambda f, q: path.path_distance(env, f, q)))

    def timed(fn):
        fn()  # compiles
        times = []
        for _ in range(config.repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    def field_cost():
        fields = fields_fn(scenarios, heights)
        wall = timed(lambda: fields_fn(scenarios, heights).block_until_ready())
        codes = np.asarray(fields)
        return fields, {
            "ms_per_scenario_one_device": 1e3 * wall / config.n,
            "grid": list(codes.shape[1:]),
            "reachable_fraction": float(np.mean(codes != path.UNREACHED)),
        }

    def evaluation_cost():
        if config.fit:
            theta, modules = inference.theta_from_json(fileio.read_json(config.fit, "fit"))
        else:
            theta, modules = THETA, default_modules()
        with_path = (*modules, *modules_by_name("path_placement"))
        agents = {
            "irl": modular.irl_policy(env, theta, modules, decoding="greedy"),
            "irl_path_weight_0": modular.irl_policy(
                env, modular.embed_theta(theta, modules, with_path), with_path, decoding="greedy"
            ),
        }
        runs = {
            name: (lambda p=policy: evaluation.evaluate(p, scenarios, config.seed, progress=False))
            for name, policy in agents.items()
        }
        out = {name: {"success_rate": run()[0]["success_rate"]} for name, run in runs.items()}
        # Interleaved pairs (one of each, in turn), so that a change of the machine's load
        # moves both sides of a pair alike: the added fraction is the median of the pairs'.
        times = {name: [] for name in runs}
        for _ in range(config.repeats):
            for name, run in runs.items():
                t0 = time.perf_counter()
                run()
                times[name].append(time.perf_counter() - t0)
        for name in runs:
            out[name]["s"] = statistics.median(times[name])
            out[name]["runs_s"] = times[name]
        ratios = [b / a for a, b in zip(times["irl"], times["irl_path_weight_0"])]
        out["added_fraction"] = statistics.median(ratios) - 1.0
        out["pairs_added_fraction"] = [r - 1.0 for r in ratios]
        return out

    def bare_agent(fields, mask):
        policy = modular.irl_policy(env, BARE, modules_by_name("path_placement"), greedy=True)
        chunks = rollout.run_chunks(env, policy, scenarios, config.seed, 250, False, masks=mask)
        parts = [jax.tree.map(np.asarray, (out, traj)) for _, _, out, traj in chunks]
        out, traj = jax.tree.map(lambda *x: np.concatenate(x), *parts)
        values = np.asarray(read(fields, traj.qpos))  # (E, T): at each decision's pose
        values_at = lambda e, t: values[e, t]
        t, success = out.t, out.success
        return {
            "success": float(success.mean()),
            "collision": float(out.collided.mean()),
            "collided_with": {
                c: int(out.collided_with[:, i].sum()) for i, c in enumerate(collision.COLLIDERS)
            },
            "timeout": float(out.timed_out.mean()),
            "median_decisions": float(np.median(t)),
            "median_decisions_success": float(np.median(t[success])) if success.any() else None,
            "decisions_off_field": int((path.off_field(values) & traj.active).sum()),
            "decisions": int(traj.active.sum()),
            "collisions": collision_details(out, traj, values_at),
        }

    clearances = jax.jit(env.clearances)

    def collision_details(out, traj, values_at):
        """Each collision's collider, and the arm's clearance from it at the decision's start,
        halfway (the first of its two physics substeps) and at its end (the mask's and the
        lookahead's poses), holding the action taken."""
        dt, details = env.config.decision_dt, []
        for e in np.flatnonzero(out.collided):
            last = int(out.t[e]) - 1
            action = int(traj.action[e, last])
            hit = [i for i, _ in enumerate(collision.COLLIDERS) if out.collided_with[e, i]]
            at = {}
            for name, k in (("start", 0.0), ("half", 0.5), ("end", 1.0)):
                q = hold_action(env, traj.qpos[e, last], action, k)[0]
                clear = np.asarray(clearances(q, scenarios[e], heights[e], (last + k) * dt))
                at[name] = [round(float(clear[i]), 3) for i in hit]
            details.append(
                {
                    "episode": int(e),
                    "with": [collision.COLLIDERS[i] for i in hit],
                    "decision": last,
                    "action": action,
                    "clearance_m": at,
                    "path_distance": float(values_at(e, last)),
                }
            )
        return details

    def run() -> dict:
        fields, cost = field_cost()
        result = {"config": dataclasses.asdict(config), "field": cost}
        result["evaluation"] = evaluation_cost()
        result["bare"] = {mask: bare_agent(fields, mask) for mask in config.masks}
        return result

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=PathBarConfig.n)
    parser.add_argument("--fit", default=None, help="the IRL agent's fit JSON for the cost run")
    parser.add_argument("--repeats", type=int, default=PathBarConfig.repeats)
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args()
    from excavator_jax.apps.cli import _use_host_cores

    _use_host_cores()  # one CPU device per core, as the command line has
    config = PathBarConfig(n=args.n, fit=args.fit, repeats=args.repeats)
    out = make_run(config)()
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
