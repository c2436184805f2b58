"""One scenario's path distance: the field over swing × boom, the rock's region and a greedy path.

Draws, for one LHS scenario (seed 7, index 23 by default: one where the rock lengthens the way of
thousands of nodes), the dump area's path distance (``irl.path``) over the swing and boom angles,
at each (swing, boom) the smallest over the stick's nodes; where the rock keeps the arm within
``PathConfig.margin`` at every stick angle (solid) or at some (hatched); and the poses of the bare
field's agent (all the weight on ``path_placement``, greedy, under ``no_obstacles``) from the
scenario's start to the dump area. Writes ``docs/figures/path_field.png`` unless told otherwise.

Run from the repository root::

    python -m experiments.path_figure [--seed 7] [--index 23] [--out docs/figures/path_field.png]
"""

from __future__ import annotations

import argparse

import numpy as np

#: The bare field's agent (``experiments/path_bar.py``).
BARE = {"r": [1.0], "gamma": [0.99], "eta": 1.0}


def field_and_path(seed: int, index: int):
    """``(nodes, field, rock, qpos, outcome)``: the grid's angles, the field in decisions (inf
    where unreached), the rock's blocked nodes, the greedy path's poses and its outcome."""
    import jax
    import jax.numpy as jnp

    from excavator_jax.agents import modular
    from excavator_jax.irl import free_space, path
    from excavator_jax.irl.modules import modules_by_name
    from excavator_jax.runs import evaluation
    from excavator_jax.sim import collision
    from excavator_jax.sim.env import default_env
    from excavator_jax.sim.scenarios import sample_scenarios

    env = default_env()
    config = path.PathConfig()
    scenarios = sample_scenarios(index + 1, seed=seed)[np.array([index])]
    scenario = scenarios[0]
    heights = env.terrain_heights(scenario)
    field = np.asarray(jax.jit(lambda s, h: path.path_field(env, s, h, config))(scenario, heights))
    lower, spacing, shape = free_space.grid_axes(env, config)
    index_grid = np.stack(np.meshgrid(*map(np.arange, shape), indexing="ij"), -1)
    nodes = (lower + spacing * index_grid).astype(np.float32)
    rock = collision.COLLIDERS.index("rock")
    clear = jax.jit(lambda q: env.clearances(q, scenario, heights, 0.0)[..., rock])
    blocked = np.asarray(clear(jnp.asarray(nodes))) <= config.margin
    policy = modular.irl_policy(env, BARE, modules_by_name("path_placement"), greedy=True)
    results, traj = evaluation.rollout_episodes(
        policy, scenarios, 0, env=env, progress=False, trajectories=True, mask="no_obstacles"
    )
    steps = int(results.decisions[0])
    qpos = np.asarray(traj.qpos[0, : steps + 1])
    decisions = np.where(field == path.UNREACHED, np.inf, field * config.cell_decisions)
    outcome = (
        "success" if results.success[0] else ("collision" if results.collided[0] else "timeout")
    )
    return nodes, decisions, blocked, qpos, f"{outcome} in {steps} decisions"


def draw(nodes, decisions, blocked, qpos, outcome, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    swing, boom = nodes[:, 0, 0, 0], nodes[0, :, 0, 1]
    best = np.min(decisions, axis=2)  # (S, B): the best stick angle's distance
    fig, ax = plt.subplots(figsize=(8, 4.8), constrained_layout=True)
    shown = np.ma.masked_invalid(best.T)
    mesh = ax.pcolormesh(swing, boom, shown, shading="nearest", cmap="viridis")
    ax.set_facecolor("0.85")  # no stick angle reaches the dump area from there
    fig.colorbar(mesh, ax=ax, label="path distance to the dump area, decisions (best stick)")
    every, some = np.all(blocked, axis=2).T, np.any(blocked, axis=2).T
    ax.contourf(swing, boom, every.astype(float), levels=[0.5, 1.5], colors=["tab:red"], alpha=0.8)
    ax.contourf(swing, boom, some.astype(float), levels=[0.5, 1.5], colors="none", hatches=["//"])
    ax.contour(swing, boom, some.astype(float), levels=[0.5], colors="tab:red", linewidths=1)
    ax.plot(qpos[:, 0], qpos[:, 1], color="white", lw=2, label=f"greedy on the field: {outcome}")
    ax.plot(qpos[0, 0], qpos[0, 1], "o", color="white")
    ax.set_xlabel("swing, rad")
    ax.set_ylabel("boom, rad")
    ax.set_title("the rock within the margin at every stick angle (solid), at some (hatched)")
    ax.legend(loc="lower left")
    fig.savefig(out, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--index", type=int, default=23)
    parser.add_argument("--out", default="docs/figures/path_field.png")
    args = parser.parse_args()
    draw(*field_and_path(args.seed, args.index), out=args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
