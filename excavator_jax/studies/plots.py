"""Figures of the report: trajectories seen from above and from the side, failures, difficulty.

All functions take plain arrays, write one PNG atomically, and use matplotlib's Agg backend.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from excavator_jax.core import fileio
from excavator_jax.sim import collision
from excavator_jax.sim.scenarios import scene_poses
from excavator_jax.sim.scene import arm_points_on_host

COLOURS = {"expert": "tab:green", "irl": "tab:blue", "bc": "tab:orange", "random": "tab:grey"}


def _save(fig, path: str) -> None:
    try:
        fileio.save_figure(fig, path, dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)


@functools.partial(jax.jit, static_argnums=1)
def _truck_at_start(scenario, objects):
    """The truck's boxes and its dump area's centre at time 0: one compiled program, where the
    poses computed eagerly compile a dozen small ones."""
    poses = scene_poses(scenario, 0.0, objects)
    dump = poses.truck_centre + collision.rotate_z(
        jnp.asarray(objects.dump_centre, jnp.float32), scenario.truck_yaw
    )
    return collision.truck_box_poses(poses, objects), dump


def _scene_top(ax, env, scenario) -> None:
    rock = plt.Circle(
        np.asarray(scenario.rock_xy),
        float(scenario.rock_radius),
        color="saddlebrown",
        alpha=0.6,
        label="rock",
    )
    ax.add_patch(rock)
    boxes, dump = _truck_at_start(scenario, env.objects)
    for centre, half in boxes:
        _box(
            ax, np.asarray(centre)[:2], np.asarray(half)[:2], float(scenario.truck_yaw), "slategrey"
        )
    _box(
        ax,
        np.asarray(dump)[:2],
        np.asarray(env.objects.dump_half)[:2],
        float(scenario.truck_yaw),
        "limegreen",
    )
    heading = float(scenario.rover_heading)
    start = np.asarray(scenario.rover_xy)
    end = start + float(scenario.rover_speed) * 15.0 * np.array([np.cos(heading), np.sin(heading)])
    ax.plot(*np.stack([start, end]).T, "--", color="purple", lw=1, label="rover path")
    ax.plot(0, 0, "ks", ms=8, label="excavator")


def _box(ax, centre, half, yaw, colour) -> None:
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * half
    c, s = np.cos(yaw), np.sin(yaw)
    pts = corners @ np.array([[c, s], [-s, c]]) + centre
    ax.fill(pts[:, 0], pts[:, 1], color=colour, alpha=0.35)


def bucket_path(env, qpos: np.ndarray, length: int) -> np.ndarray:
    """``(length, 3)`` bucket centres for the first ``length`` recorded joint angles."""
    return arm_points_on_host(qpos[:length], env.arm)[:, 3]


def plot_trajectories(
    env, scenario, paths: dict[str, np.ndarray], path: str, title: str = ""
) -> None:
    """Bucket paths of several agents in one episode, from above and from the side."""
    fig, (top, side) = plt.subplots(1, 2, figsize=(11, 5))
    _scene_top(top, env, scenario)
    for name, p in paths.items():
        colour = COLOURS.get(name.split()[0], None)
        top.plot(p[:, 0], p[:, 1], color=colour, lw=2, label=name)
        radial = np.hypot(p[:, 0], p[:, 1])
        side.plot(np.unwrap(np.arctan2(p[:, 1], p[:, 0])), p[:, 2], color=colour, lw=2, label=name)
        top.plot(*p[0, :2], "o", color=colour)
        del radial
    top.set_aspect("equal")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.legend(fontsize=7, loc="best")
    top.set_title("from above")
    side.axhline(
        env.objects.dump_centre[2] - env.objects.dump_half[2],
        color="limegreen",
        ls=":",
        label="dump area floor",
    )
    side.set_xlabel("swing azimuth (rad)")
    side.set_ylabel("bucket height (m)")
    side.set_title("from the side (height along the swing)")
    side.legend(fontsize=7)
    fig.suptitle(title)
    _save(fig, path)


def plot_failures(env, cases: list[tuple[object, np.ndarray, str]], path: str) -> None:
    """Up to four failed episodes: the bucket path from above and the boom angle over time."""
    cases = cases[:4] or []
    n = max(1, len(cases))
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 7), squeeze=False)
    for i, (scenario, qpos, label) in enumerate(cases):
        p = bucket_path(env, qpos, len(qpos))
        _scene_top(axes[0, i], env, scenario)
        axes[0, i].plot(p[:, 0], p[:, 1], color="tab:blue", lw=2)
        axes[0, i].set_aspect("equal")
        axes[0, i].set_title(label, fontsize=9)
        axes[1, i].plot(qpos[:, 1], color="tab:blue", label="boom")
        axes[1, i].axhline(env.arm.joint_lower[1], color="k", ls=":", label="boom minimum")
        axes[1, i].set_xlabel("decision")
        axes[1, i].set_ylabel("boom angle (rad)")
        axes[1, i].legend(fontsize=7)
    if not cases:
        axes[0, 0].text(0.5, 0.5, "no failures", ha="center")
    _save(fig, path)


def plot_difficulty(bins: dict[str, tuple[np.ndarray, dict[str, np.ndarray]]], path: str) -> None:
    """Success rate against scene difficulty measures, one panel per measure.

    ``bins`` maps a measure's label to ``(bin centres, {agent: success rate per bin})``.
    """
    fig, axes = plt.subplots(1, len(bins), figsize=(5.5 * len(bins), 4), squeeze=False)
    for ax, (label, (centres, rates)) in zip(axes[0], bins.items()):
        for agent, rate in rates.items():
            ax.plot(centres, rate, "o-", color=COLOURS.get(agent), label=agent)
        ax.set_xlabel(label)
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(fontsize=8)
    _save(fig, path)
