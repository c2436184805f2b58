"""Where the expert's decision time goes: its act and the pieces of its plan cost.

One decision of ``B`` episodes (states reset on LHS scenarios and stepped a few random
decisions), on one CPU device: the whole act (``jit(vmap(act))``, and in blocks of
``expert.ACT_BLOCK`` episodes as the rollouts run it), then each piece of the plan
cost alone on the same poses (82 plans x 24 checked poses per episode): the kinematics, the
rock, the rover, the truck, the terrain, the machine's body and the dump area. Medians of
``--repeats`` runs after a warm-up, in milliseconds.

    python experiments/profile_expert.py [--episodes 128] [--repeats 7] [--out profile.json]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import excavator_jax as ex
from excavator_jax.agents import expert
from excavator_jax.sim import collision, terrain
from excavator_jax.sim.env import hold_action
from excavator_jax.sim.scene import arm_points


def median_ms(fn, *args, repeats: int) -> float:
    """Median wall time of ``fn(*args)`` in ms, after one warm-up call (its compilation)."""
    jax.block_until_ready(fn(*args))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(runs))


def batch_states(env, episodes: int, seed: int = 0):
    """``episodes`` states, each a few random allowed decisions into its LHS scenario."""
    scenarios = ex.sample_scenarios(episodes, seed=seed)
    states = jax.jit(jax.vmap(env.reset))(scenarios)

    def random_step(state, key):
        logits = jnp.where(state.allowed, 0.0, -jnp.inf)
        return env.step(state, jax.random.categorical(key, logits))

    step = jax.jit(jax.vmap(random_step))
    for k in range(5):
        states = step(states, jax.random.split(jax.random.key(seed + k), episodes))
    return states


def checked_poses(env, states, config: expert.ExpertConfig, seed: int = 0):
    """The planner's checked joint angles ``(B, K, 2H, 3)`` and their times ``(B, 2H)``."""
    dt = env.config.decision_dt
    h = config.horizon

    def one(state, key):
        carry = expert.expert_init(state, key, config)
        plans = expert.candidate_plans(carry, key, config)

        def integrate(plan):
            def stepq(q, a):
                q_next, _ = hold_action(env, q, a, 1)
                return q_next, q_next

            _, q_end = jax.lax.scan(stepq, state.qpos, plan)
            q_start = jnp.concatenate([state.qpos[None], q_end[:-1]])
            return jnp.stack([(q_start + q_end) / 2, q_end], axis=1).reshape(2 * h, 3)

        qs = jax.vmap(integrate)(plans)
        times = env.time_s(state) + dt * (jnp.arange(2 * h, dtype=jnp.float32) + 1.0) / 2.0
        return qs, times

    keys = jax.random.split(jax.random.key(seed), states.t.shape[0])
    return jax.jit(jax.vmap(one))(states, keys)


def profile(episodes: int, repeats: int) -> dict:
    env = ex.make_env()
    config = expert.ExpertConfig()
    states = batch_states(env, episodes)
    act = expert.expert_act_fn(env, config)
    style = expert.ExpertStyle()

    def one_act(state, key):
        carry = expert.expert_init(state, key, config)
        return act(style, carry, state, key)[0]

    keys = jax.random.split(jax.random.key(1), episodes)
    out = {"episodes": episodes, "plans": config.num_candidates, "poses": 2 * config.horizon}
    out["act_ms"] = median_ms(jax.jit(jax.vmap(one_act)), states, keys, repeats=repeats)
    # The same act in blocks of ``ACT_BLOCK`` episodes, as the rollouts run it.
    blocked = lambda s, k: jax.lax.map(lambda x: one_act(*x), (s, k), batch_size=expert.ACT_BLOCK)
    out["act_blocked_ms"] = median_ms(jax.jit(blocked), states, keys, repeats=repeats)

    qs, times = checked_poses(env, states, config)
    poses = jax.jit(jax.vmap(env.poses))(states.scenario, times)  # (B, 2H)
    # Broadcast over the plans: (B, 1, 2H) against points (B, K, 2H, 4, 3).
    poses = jax.tree.map(lambda x: x[:, None], poses)
    heights = states.heights[:, None, None]  # (B, 1, 1, rows, cols)
    points = jax.jit(lambda q: arm_points(q, env.arm))(qs)
    arm, objects, tcfg = env.arm, env.objects, env.config.terrain

    def terrain_part(points, heights):
        # vmapped over episodes: each episode's heights with its own points
        def per_episode(p, h):
            return collision.terrain_clearance(p, h[0, 0], arm, tcfg)

        return jax.vmap(per_episode)(points, heights)

    pieces = {
        "kinematics": (lambda q: arm_points(q, arm), qs),
        "rock": (lambda p, s: collision.rock_clearance(p, s, arm), points, poses),
        "rover": (lambda p, s: collision.rover_clearance(p, s, arm, objects), points, poses),
        "truck": (lambda p, s: collision.truck_clearance(p, s, arm, objects), points, poses),
        "terrain": (terrain_part, points, heights),
        "body": (lambda p: collision.body_clearance(p, arm, objects), points),
        "dump": (lambda p, s: collision.dump_sdf(p[..., 3, :], s, objects), points, poses),
    }
    out["pieces_ms"] = {
        name: median_ms(jax.jit(fn), *args, repeats=repeats) for name, (fn, *args) in pieces.items()
    }
    out["heightfield"] = [terrain.TerrainConfig().rows, terrain.TerrainConfig().cols]
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=128)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    out = profile(args.episodes, args.repeats)
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
