"""The hydraulic machine's MJX dynamics against MuJoCo's C engine, on more episodes than the test's.

``tests/test_hydraulic.py`` steps one fixed held-action sequence from four scenarios' start poses
through ``Env.physics_substep`` (float32) and through a numpy reimplementation of the drive law on
MuJoCo's C engine (float64: ``mujoco.mj_forward``, ``mj_fullM`` and ``qfrc_bias``, the mixed solve
of the drives' and the end stops' torques, set as ``ctrl`` and ``qfrc_applied``, ``mj_step``), and
checks that the joint angles agree within its tolerance. This script does the same on
``--episodes`` LHS scenarios (their start poses and payloads), each with its own random sequence
of held actions (each action held ``--hold`` decisions, a range, drawn uniformly; ``--decisions``
in all), and reports, as JSON, the largest and median over episodes of each episode's largest
joint-angle difference (radians), the largest per joint, and the largest difference of the
drives' torques as a fraction of the pressure limit. With the defaults (20 episodes of 60
decisions, seed 0; the mass matrix in closed form, ``sim.arm_dynamics``): 9.6e-7 rad at most (the
stick's), 2.1e-7 rad the median, torques within 7.8e-6 of the limit; with ``--decisions 150``:
1.8e-6 rad, 5.1e-7 rad, 2.1e-5.

Run from the repository root::

    python -m experiments.hydraulic_checks [--episodes 20] [--seed 0] [--decisions 60]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from excavator_jax.core.names import NUM_ACTIONS
from excavator_jax.sim.config import EnvConfig
from excavator_jax.sim.env import make_env
from excavator_jax.sim.scenarios import sample_scenarios
from tests.test_hydraulic import c_rollout, mjx_rollout_fn


def held_actions(rng: np.random.Generator, decisions: int, hold: tuple[int, int]) -> np.ndarray:
    """``(decisions,)`` int32: random actions, each held a uniform ``hold[0]..hold[1]`` decisions."""
    out: list[int] = []
    while len(out) < decisions:
        out += [int(rng.integers(NUM_ACTIONS))] * int(rng.integers(hold[0], hold[1] + 1))
    return np.asarray(out[:decisions], np.int32)


def compare(episodes: int, seed: int, decisions: int, hold: tuple[int, int]) -> dict:
    env = make_env(EnvConfig(dynamics="hydraulic"))
    mjx_run = mjx_rollout_fn(env)
    scenarios = sample_scenarios(episodes, seed=seed)
    rng = np.random.default_rng(seed)
    limit = np.asarray(env.hydraulics.torque_limit)
    angle, torque, start = [], [], time.perf_counter()
    for s in scenarios:
        kg, actions = float(s.payload_kg), held_actions(rng, decisions, hold)
        qpos, _, ctrl = mjx_run(kg, s.start_qpos, actions)
        c = c_rollout(env.mj_model, kg, s.start_qpos, actions, env.substeps)
        angle.append(np.abs(qpos - c["qpos"]).max(axis=0))
        torque.append((np.abs(ctrl - c["ctrl"]) / limit).max())
    angle = np.array(angle)  # (episodes, 3): each episode's largest difference per joint
    worst = angle.max(axis=1)
    return {
        "episodes": episodes,
        "seed": seed,
        "decisions": decisions,
        "substeps": env.substeps,
        "largest_angle_difference_rad": float(worst.max()),
        "median_angle_difference_rad": float(np.median(worst)),
        "largest_angle_difference_per_joint_rad": dict(
            zip(("swing", "boom", "stick"), map(float, angle.max(axis=0)), strict=True)
        ),
        "worst_episode": int(np.argmax(worst)),
        "largest_torque_difference_of_limit": float(max(torque)),
        "seconds": round(time.perf_counter() - start, 2),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="scenarios (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="scenarios' and actions' seed")
    parser.add_argument("--decisions", type=int, default=60, help="decisions per episode")
    parser.add_argument("--hold", type=int, nargs=2, default=(3, 10), metavar=("MIN", "MAX"))
    args = parser.parse_args(argv)
    print(json.dumps(compare(args.episodes, args.seed, args.decisions, tuple(args.hold)), indent=2))


if __name__ == "__main__":
    main()
