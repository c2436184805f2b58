"""How far the kinematic lookahead is off on the hydraulic machine.

At every recorded decision of a demonstration set recorded on the hydraulic machine
(``excavator-jax demos --dynamics hydraulic``), each action is held for the lookahead's horizon
twice: at the commanded speed (the kinematic rollout, ``env.hold_action``) and through the
machine's dynamics from the recorded joint angles, rates and valve states (the dynamic rollout,
``Env.hold_rollout``, whose poses are the environment's: ``tests/test_dynamic_lookahead.py``).
The error is the distance between the two bucket positions at the end of the lookahead, metres:
median, 95th percentile and largest, over every action and over the demonstrated ones, and by
action.

Run from the repository root::

    python -m experiments.lookahead_error --demos demos_hydraulic.npz [--horizon 8]
"""

from __future__ import annotations

import argparse
import json


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True, help="demonstrations on the hydraulic machine")
    parser.add_argument("--horizon", type=int, default=8, help="lookahead decisions (8)")
    args = parser.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from excavator_jax.core.names import ACTIONS, NUM_ACTIONS
    from excavator_jax.irl.features import demo_arm_states
    from excavator_jax.runs.demos import load_demos
    from excavator_jax.sim.config import EnvConfig
    from excavator_jax.sim.env import hold_action, make_env
    from excavator_jax.sim.scene import arm_points

    env = make_env(EnvConfig(dynamics="hydraulic"))
    demos = load_demos(args.demos)
    arms = demo_arm_states(env, demos.qpos, demos.obs, demos.actions)
    episode, t = np.nonzero(np.asarray(demos.valid))
    actions = jnp.arange(NUM_ACTIONS)
    h = args.horizon

    @jax.jit
    def errors(e, arm):
        scenario = jax.tree.map(lambda x: jnp.asarray(x)[e], demos.scenarios)
        model = env.physics_model(scenario)
        dynamic, _ = env.hold_rollout(model, arm, actions, h)
        kinematic, _ = hold_action(env, arm.qpos, actions, h)
        bucket = lambda q: arm_points(q, env.arm)[..., 3, :]
        return jnp.linalg.norm(bucket(dynamic[:, -1]) - bucket(kinematic), axis=-1)  # (A,)

    rows = jax.tree.map(lambda x: jnp.asarray(x[episode, t]), arms)
    err = np.asarray(jax.lax.map(lambda x: errors(*x), (jnp.asarray(episode), rows)))
    taken = err[np.arange(episode.size), np.asarray(demos.actions)[episode, t].astype(int)]

    def summary(x):
        x = np.asarray(x, np.float64).ravel()
        return {
            "median_m": float(np.median(x)),
            "p95_m": float(np.percentile(x, 95)),
            "max_m": float(x.max()),
        }

    out = {
        "demos": args.demos,
        "decisions": int(episode.size),
        "horizon": h,
        "every_action": summary(err),
        "demonstrated_action": summary(taken),
        "by_action": {a: summary(err[:, i]) for i, a in enumerate(ACTIONS)},
    }
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
