"""Time the paper's 81-configuration BC grid search on a synthetic demonstration set.

The dataset imitates the simulator's contract: 40 episodes x 50 steps, D = 16 features on mixed
scales, a 7-action mask with the demonstrated action always allowed, and an expert that takes the
allowed action maximising a fixed linear function of the observation. The script reports

- the wall time of the whole ``grid_search`` over ``PAPER_GRID`` (compilation included; target
  under 2 minutes on a 2-core CPU) with shape groups looped (optionally also under ``vmap``), and
- for one shape group (width 256, depth 4, the most expensive), the ratio of training its 9
  configurations one after another to training them together under ``vmap`` (both warmed up, so
  compile time is excluded; interleaved repeats, fastest kept), measured in the same process.

Run, with the package installed (``pip install -e .``): ``python experiments/bench_bc_grid.py``
(``--help`` for sizes; ``--full-vmap 1`` also times the whole grid under ``vmap``).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np
from flax import nnx

from excavator_jax.agents import bc


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Sizes of the synthetic benchmark."""

    episodes: int = 40
    steps: int = 50
    features: int = 16
    allowed_prob: float = 0.6  # chance that each action is allowed at a timestep
    seed: int = 0
    batch_size: int = bc.BCConfig.batch_size  # of every configuration
    repeats: int = 1  # of the interleaved vmap-vs-loop timing of one shape group
    full_vmap: int = 0  # 1: also time the whole grid under vmap (another 2-4 minutes)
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
        grids = {}
        for vectorized in (False, True)[: 1 + config.full_vmap]:  # compilation included
            result, seconds = timed(
                lambda v=vectorized: bc.grid_search(
                    *data, grid=bc.PAPER_GRID, base=base, vectorized=v
                )
            )
            grids[vectorized] = (result, seconds)
        if not config.full_vmap:  # compile the vmap path for the group, untimed
            bc.grid_search(*data, grid=group, base=base, vectorized=True, progress=False)
        # Both paths are compiled now. The CPU may be shared, so interleave the two paths and
        # keep each one's fastest repeat.
        group_s = {False: [], True: []}
        for _ in range(config.repeats):
            for vectorized in (False, True):
                _, seconds = timed(
                    lambda v=vectorized: bc.grid_search(
                        *data, grid=group, base=base, vectorized=v, progress=False
                    )
                )
                group_s[vectorized].append(seconds)
        full = grids[False][0]
        return {
            "samples": len(data[1]),
            "configurations": len(full.table),
            "grid_loop_s": grids[False][1],
            "grid_vmap_s": grids[True][1] if True in grids else float("nan"),
            "group": f"width {config.group_width}, depth {config.group_depth}",
            "group_vmap_s": min(group_s[True]),
            "group_loop_s": min(group_s[False]),
            "group_repeats": group_s,
            "loop_over_vmap": min(group_s[False]) / min(group_s[True]),
            "best": full.best,
            "same_selection": grids[True][0].config == full.config if True in grids else None,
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
    print(
        f"paper grid: {r['configurations']} configurations, wall time (compilation included):"
        f" loop {r['grid_loop_s']:.1f} s, vmap {r['grid_vmap_s']:.1f} s;"
        f" same selection: {r['same_selection']}"
    )
    print(
        f"shape group {r['group']}: vmap {r['group_vmap_s']:.2f} s, loop {r['group_loop_s']:.2f} s,"
        f" loop/vmap = {r['loop_over_vmap']:.2f} (fastest of {config.repeats}; all: {r['group_repeats']})"
    )
    print(f"epochs run per configuration: {r['epochs_run']}")
    print(f"selected: {r['best']}")


if __name__ == "__main__":
    main()
