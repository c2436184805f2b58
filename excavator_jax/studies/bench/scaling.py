"""The bench's ``scaling`` comparison: wall time of ``eval_irl`` on both sides against the number
of episodes and against the lookahead horizon, and its plot (``<out>_scaling.png``).

Every point comes from ``eval_irl.make_measure``, so a point already measured (``eval_irl``'s
episodes at horizon :data:`EVAL_HORIZON`) is not measured again.
"""

from __future__ import annotations

import os

from excavator_jax.core import fileio
from excavator_jax.studies.bench.config import EVAL_HORIZON, BenchConfig


def scaling_curves(measure, config: BenchConfig, progress=print) -> dict:
    """Seconds of both sides against episodes (horizon :data:`EVAL_HORIZON`) and against the
    horizon (at ``horizon_episodes``); points ``measure`` has already taken are not taken
    again."""

    def curve(axis: str, points) -> dict:
        row = {axis: [], "jax_s": [], "native_s": [], "pair_ratios": []}
        for value, n, h in points:
            t = measure(n, h)
            row[axis].append(value)
            for key in ("jax_s", "native_s", "pair_ratios"):
                row[key].append(t[key])
            label = f"{n} episodes" if axis == "n" else f"horizon {h}"
            progress(f"  scaling: {label}, JAX {t['jax_s']:.2f} s, native {t['native_s']:.2f} s")
        return row

    episodes = curve("n", [(n, n, EVAL_HORIZON) for n in config.scaling_episodes])
    horizon = curve("h", [(h, config.horizon_episodes, h) for h in config.scaling_horizons])
    return {
        "episodes": {**episodes, "repeats": [config.repeats] * len(config.scaling_episodes)},
        "horizon": {**horizon, "episodes": config.horizon_episodes},
    }


def plot_scaling(scaling: dict, path: str) -> None:
    """Two panels: seconds against episodes (log-log) and against the horizon."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    ep, hz = scaling["episodes"], scaling["horizon"]
    for side, label in (("jax_s", "excavator_jax (JAX)"), ("native_s", "native MuJoCo + NumPy")):
        a.loglog(ep["n"], ep[side], "o-", label=label)
        b.plot(hz["h"], hz[side], "o-", label=label)
    a.set(
        xlabel="episodes",
        ylabel="wall time, s",
        title=f"IRL-agent evaluation, horizon {EVAL_HORIZON}",
    )
    b.set(
        xlabel="lookahead horizon, decisions",
        ylabel="wall time, s",
        title=f"{hz['episodes']} episodes",
    )
    for ax in (a, b):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    with fileio.atomic_open(path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)
    plt.close(fig)


def scaling_png(out: str) -> str:
    root, _ = os.path.splitext(out)
    return root + "_scaling.png"
