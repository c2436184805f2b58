"""The collision model against MuJoCo's own geometry, at a larger sample than the test's.

``tests/test_geometry_vs_mujoco.py`` compares ``collision.arm_clearances`` with
``mujoco.mj_geomDistance`` on the MJCF's geoms in 4 scenarios. This script runs the same
comparison (the test's scene and its poses: random ones facing the rock, the truck or the rover,
contacts bisected from them, poses just above the ground) on ``--n`` scenarios and reports, per
collider: the poses compared, the largest difference where both say apart, how many poses only
the library calls in contact, how many poses in contact for MuJoCo the library calls clear (and
by how much), and for the terrain how far the
lower bound lies below MuJoCo's distance near the ground (median, 90th percentile, largest).

Run from the repository root::

    python -m experiments.geometry_audit [--n 30] [--seed 31] [--json out.json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import excavator_jax as ex
from excavator_jax.sim import collision
from excavator_jax.sim.collision import COLLIDERS
from excavator_jax.sim.env import default_env
from tests.test_geometry_vs_mujoco import clearances_against_mujoco


def compare(n: int, seed: int):
    """``(mine, theirs)``, ``(N, len(COLLIDERS))`` each: the library's and MuJoCo's clearances."""
    scenarios = ex.sample_scenarios(n, seed=seed)
    return clearances_against_mujoco(default_env(), scenarios, np.random.default_rng(seed))


def summary(mine: np.ndarray, theirs: np.ndarray, margin: float = 0.15) -> dict:
    out = {"poses": int(mine.shape[0])}
    for k, name in enumerate(COLLIDERS):
        a, b = mine[:, k], theirs[:, k]
        apart, contact = b > 0, b <= 0
        missed = contact & (a > 0)
        # Apart for MuJoCo, in contact for the library: where a capsule's axis passes through a
        # box, MuJoCo 4.0.1's capsule-box distance can report the capsule apart (a brute-force
        # sampling of the axis agrees with the library; tests/test_collision.py checks the
        # closed form against one).
        through = apart & (a < 0)
        row = {
            "apart": int(apart.sum()),
            "contact": int(contact.sum()),
            "largest_difference_apart_m": float(
                np.max(np.abs(a - b)[apart & ~through], initial=0.0)
            ),
            "contact_for_the_library_only": int(through.sum()),
            "contacts_called_clear": int(missed.sum()),
            "largest_clearance_called_at_contact_m": float(np.max(a[missed], initial=0.0)),
        }
        if name == "terrain":
            # MuJoCo's heightfield distance is trusted within its small distmax only.
            near = apart & (b < margin)
            below = (b - a)[near]
            row.update(
                near_ground=int(near.sum()),
                understated_median_m=float(np.median(below)) if below.size else None,
                understated_p90_m=float(np.percentile(below, 90)) if below.size else None,
                understated_max_m=float(below.max()) if below.size else None,
                tolerance_m=collision.TERRAIN_TOLERANCE,
            )
        out[name] = row
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=30)
    parser.add_argument("--seed", type=int, default=31)
    parser.add_argument("--json", default=None, help="write the figures to this file")
    args = parser.parse_args()
    text = json.dumps(summary(*compare(args.n, args.seed)), indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
