"""What ``path.BLOCKED_STEP`` trades: how well the field fits a demonstrator, and how well the
bare field's agent keeps off the rock.

``path.path_distance`` counts a node of no distance (an obstacle's, within the margin) one
``BLOCKED_STEP`` of cells beyond the nearest node around the pose that has one. For each step
given, in its own process (the constant is read when a program is traced):

* ``demos``: of the demonstrations ``--demos`` (``excavator-jax demos``' file), the share of
  decisions whose action is the field's best among the allowed ones (within 0.25 decision), and
  the share a decision or more worse;
* ``bare``: the bare field's agent (all the weight on ``path_placement``, greedy) on ``--n`` LHS
  scenarios of seed 1, under ``no_obstacles`` and ``oracle``: success, collisions (the rock's),
  timeouts.

Run from the repository root::

    python -m experiments.path_blocked_step --demos demos.npz [--steps 1,3,8] [--n 300]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys


def measure(step: float, demos_file: str, n: int) -> dict:
    """The figures of one step (call in a fresh process)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from excavator_jax.irl import path

    path.BLOCKED_STEP = step
    from excavator_jax.agents import modular
    from excavator_jax.irl.modules import modules_by_name
    from excavator_jax.runs import rollout
    from excavator_jax.runs.demos import load_demos
    from excavator_jax.sim.env import NUM_ACTIONS, default_env, hold_action
    from excavator_jax.sim.scenarios import sample_scenarios

    env, config = default_env(), path.PathConfig()
    demos = load_demos(demos_file)
    heights = jax.vmap(env.terrain_heights)(demos.scenarios)
    fields = path.path_fields(env, demos.scenarios, heights, config)
    episode, t = np.nonzero(np.asarray(demos.valid))
    after = jax.vmap(lambda q: hold_action(env, q, jnp.arange(NUM_ACTIONS), 1)[0])
    poses = after(jnp.asarray(demos.qpos[episode, t]))
    read = jax.vmap(lambda e, q: path.path_distance(env, fields[e], q, config))
    d = np.asarray(read(jnp.asarray(episode), poses))
    taken = d[np.arange(episode.size), np.asarray(demos.actions)[episode, t].astype(int)]
    best = np.where(np.asarray(demos.masks)[episode, t], d, np.inf).min(1)
    out = {
        "step": step,
        "demos": {
            "decisions": int(episode.size),
            "best": float(np.mean(taken <= best + 0.25)),
            "worse_by_a_decision": float(np.mean(taken > best + 1.0)),
            "off_field": int(path.off_field(taken, config).sum()),
        },
        "bare": {},
    }
    scenarios = sample_scenarios(n, seed=1)
    bare = {"r": [1.0], "gamma": [0.99], "eta": 1.0}
    policy = modular.irl_policy(env, bare, modules_by_name("path_placement"), greedy=True)
    for mask in ("no_obstacles", "oracle"):
        chunks = rollout.run_chunks(env, policy, scenarios, 0, n, False, masks=mask)
        o = jax.tree.map(
            lambda *x: np.concatenate(x), *[jax.tree.map(np.asarray, c[2]) for c in chunks]
        )
        out["bare"][mask] = {
            "success": float(o.success.mean()),
            "collisions": float(o.collided.mean()),
            "rock_collisions": int(o.collided_with[:, 0].sum()),
            "timeouts": float(o.timed_out.mean()),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True, help="a demonstrations file (demos.npz)")
    parser.add_argument("--steps", default="1,3,8", help="the steps to try, cells")
    parser.add_argument("--n", type=int, default=300, help="LHS episodes of the bare agent")
    parser.add_argument("--json", default=None, help="write the figures to this file")
    parser.add_argument("--one", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(measure(args.one, args.demos, args.n)))
        return
    rows = []
    for step in (float(s) for s in args.steps.split(",")):
        argv = [sys.executable, "-m", "experiments.path_blocked_step", "--demos", args.demos]
        argv += ["--n", str(args.n), "--one", str(step)]
        done = subprocess.run(argv, check=True, capture_output=True, text=True)
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            f.write(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
