"""Why the greedy IRL agent collides: what its lookahead saw at the decision before each contact.

    python -m experiments.collision_audit [--n 500] [--seed 1] [--mask no_obstacles]
        [--contact-margin 0.05]

Runs the greedy IRL agent (θ of the bench, the paper's two modules) on ``n`` LHS episodes and,
for every episode that ends in a collision, looks at its last decision: the action taken, the
lookahead's time to contact for that action and that collider (``features.lookahead``: poses at
the decisions' ends, first crossing interpolated between them), and the clearance along the
decision itself sampled finely (20 points of the held action). A contact the lookahead cannot
see is one that begins and ends between two of its poses, or falls inside the first decision
while both of its ends are clear. ``--contact-margin M`` runs the agent with the lookahead's
``contact_margin`` (a collider's time to contact is the time until the arm comes within ``M``
of it), to see whether it keeps the agent off those grazes. Prints a JSON summary; writes
nothing.
"""

from __future__ import annotations

import argparse
import collections
import json

import jax
import jax.numpy as jnp
import numpy as np


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--mask", default="no_obstacles")
    parser.add_argument("--contact-margin", type=float, default=0.0, help="metres")
    args = parser.parse_args(argv)

    from excavator_jax.agents.modular import irl_policy
    from excavator_jax.irl.dataset import OBJECTS
    from excavator_jax.irl.features import LookaheadConfig, lookahead
    from excavator_jax.runs import evaluation
    from excavator_jax.sim import collision
    from excavator_jax.sim.env import default_env, hold_action
    from excavator_jax.sim.scenarios import sample_scenarios
    from excavator_jax.sim.scene import arm_points
    from excavator_jax.studies.bench.config import THETA

    env = default_env()
    scenarios = sample_scenarios(args.n, args.seed)
    config = LookaheadConfig(contact_margin=args.contact_margin)
    policy = irl_policy(env, THETA, decoding="greedy", lookahead_config=config)
    results, traj = evaluation.rollout_episodes(
        policy, scenarios, 0, env=env, progress=False, trajectories=True, mask=args.mask
    )
    fractions = jnp.linspace(0.0, 1.0, 21)

    @jax.jit
    def inspect(qpos, scenario, t, action):
        spatial, temporal = lookahead(env, qpos, scenario, t, config)
        q, _ = hold_action(env, qpos, action, fractions)  # (21, 3) along the decision
        times = (t + fractions) * env.config.decision_dt
        clear = collision.arm_clearances(
            arm_points(q, env.arm),
            env.poses(scenario, times),
            env.terrain_heights(scenario),
            env.arm,
            env.objects,
            env.config.terrain,
        )  # (21, len(COLLIDERS))
        return temporal[action], clear

    kinds = collections.Counter()
    rows = []
    for i in np.flatnonzero(results.collided):
        last = int(results.decisions[i]) - 1
        scenario = jax.tree.map(lambda x, i=i: jnp.asarray(x[i]), scenarios)
        action = int(traj.action[i, last])
        temporal, clear = inspect(
            jnp.asarray(traj.qpos[i, last]), scenario, jnp.asarray(last), jnp.asarray(action)
        )
        clear = np.asarray(clear)
        for c, name in enumerate(collision.COLLIDERS):
            if not results.collided_with[i, c]:
                continue
            seen = float(temporal[OBJECTS.index(name)]) if name in OBJECTS else None
            ends_clear = clear[0, c] > 0 and clear[-1, c] > 0
            inside = ends_clear and clear[:, c].min() < 0
            kind = "between the decision's ends" if inside else "at the decision's end"
            kinds[(name, kind)] += 1
            rows.append(
                {
                    "episode": int(i),
                    "collider": name,
                    "decision": last,
                    "action": action,
                    "lookahead_time_to_contact": seen,
                    "clearance_min_in_decision": float(clear[:, c].min()),
                    "clearance_at_end": float(clear[-1, c]),
                    "kind": kind,
                }
            )
    print(
        json.dumps(
            {
                "episodes": args.n,
                "mask": args.mask,
                "contact_margin": args.contact_margin,
                "success": float(results.success.mean()),
                "collisions": float(results.collided.mean()),
                "by_collider_and_kind": {f"{n}: {k}": v for (n, k), v in kinds.items()},
                "contacts": rows[:40],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
