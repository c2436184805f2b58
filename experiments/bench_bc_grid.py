"""Time the paper's 81-configuration BC grid search on a synthetic demonstration set.

The dataset imitates the simulator's contract: 40 episodes x 50 steps, D = 16 features on mixed
scales, a 7-action mask with the demonstrated action always allowed, and an expert that takes the
allowed action maximising a fixed linear function of the observation. The script reports

- the wall time of the whole ``grid_search`` over ``PAPER_GRID`` (compilation included; target
  under 2 minutes on a 2-core CPU), and
- for one shape group (width 256, depth 4, the most expensive), the ratio of training its 9
  configurations one after another to training them together under ``vmap`` (both warmed up, so
  compile time is excluded), measured in the same process.

Run: ``python experiments/bench_bc_grid.py`` (``--help`` for sizes).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np
from flax import nnx

from excavator_jax import bc


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Sizes of the synthetic benchmark."""

    episodes: int = 40
    steps: int = 50
    features: int = 16
    allowed_prob: float = 0.6  # chance that each action is allowed at a timestep
    seed: int = 0
    batch_size: int = bc.BCConfig.batch_size  # of every configuration
    vectorized: int = 0  # full grid: 1 = shape groups under vmap, 0 = one after another
    group_width: int = 256  # shape group for the vmap-vs-loop comparison
    group_depth: int = 4


def make_dataset(config: BenchConfig):
    """``(obs, actions, mask, episode_ids)`` as numpy arrays, following the BC data contract."""
    rng = np.random.default_rng(config.seed)
    n, d = config.episodes * config.steps, config.features
    weights = rng.normal(size=(d, bc.NUM_ACTIONS))
    scale = np.exp(rng.uniform(-2.0, 2.0, d))
    offset = rng.normal(size=d) * 5.0
    z = rng.normal(size=(n, d))
    obs = (z * scale + offset).astype(np.float32)
    mask = rng.random((n, bc.NUM_ACTIONS)) < config.allowed_prob
    mask[np.arange(n), rng.integers(0, bc.NUM_ACTIONS, n)] = True
    actions = np.argmax(np.where(mask, z @ weights, -np.inf), axis=-1).astype(np.int32)
    episode_ids = np.repeat(np.arange(config.episodes), config.steps)
    return obs, actions, mask, episode_ids


def make_bench(config: BenchConfig):
    """A closure that runs the benchmark and returns its figures."""
    data = make_dataset(config)
    base = bc.BCConfig(batch_size=config.batch_size)
    group = dataclasses.replace(
        bc.PAPER_GRID, width=(config.group_width,), depth=(config.group_depth,)
    )

    def timed(fn):
        start = time.perf_counter()
        result = fn()
        jax.block_until_ready(nnx.state(result.model))
        return result, time.perf_counter() - start

    def bench():
        full, full_s = timed(
            lambda: bc.grid_search(
                *data, grid=bc.PAPER_GRID, base=base, vectorized=bool(config.vectorized)
            )
        )
        # The full grid compiled one of the two paths for this shape; compile the other too, so
        # that both timings below exclude compilation.
        bc.grid_search(
            *data, grid=group, base=base, vectorized=not config.vectorized, progress=False
        )
        _, vmap_s = timed(lambda: bc.grid_search(*data, grid=group, base=base, progress=False))
        _, loop_s = timed(
            lambda: bc.grid_search(*data, grid=group, base=base, vectorized=False, progress=False)
        )
        return {
            "samples": len(data[1]),
            "configurations": len(full.table),
            "grid_wall_s": full_s,
            "group": f"width {config.group_width}, depth {config.group_depth}",
            "group_vmap_s": vmap_s,
            "group_loop_s": loop_s,
            "loop_over_vmap": loop_s / vmap_s,
            "best": full.best,
            "epochs_run": [row["epochs"] for row in full.table],
        }

    return bench


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for field in dataclasses.fields(BenchConfig):
        parser.add_argument(
            f"--{field.name.replace('_', '-')}", type=type(field.default), default=field.default
        )
    args = parser.parse_args()
    config = BenchConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(BenchConfig)})
    print(f"devices: {jax.devices()}")
    r = make_bench(config)()
    print(f"dataset: {r['samples']} timesteps, {config.features} features")
    print(f"paper grid: {r['configurations']} configurations in {r['grid_wall_s']:.1f} s (wall)")
    print(
        f"shape group {r['group']}: vmap {r['group_vmap_s']:.2f} s, loop {r['group_loop_s']:.2f} s,"
        f" loop/vmap = {r['loop_over_vmap']:.2f}"
    )
    print(f"epochs run per configuration: {r['epochs_run']}")
    print(f"selected: {r['best']}")


if __name__ == "__main__":
    main()
