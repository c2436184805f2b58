"""Shaped against flat random draws: compile time of the programs ``excavator_jax.core.rng`` serves.

JAX's counter-based draws of a multi-axis array equal a flat draw reshaped, bit for bit; XLA's
CPU backend compiles the flat one faster. This compiles each pair in one process, afresh
(``experiments.compile_pieces.compile_seconds``: ``jax.clear_caches()`` and a new lowering each
time; no persistent cache), the two forms in turn, ``--rounds`` times, and reports the median wall
and CPU seconds of each form, their CPU ratio (shaped / flat) and whether the outputs are equal:

* ``synthetic``: the synthetic data set's distances, masks and padding for 64 episodes of 50
  timesteps (``synthetic._draw_distances``; the shaped form draws with ``jax.random.uniform``);
* ``terrain``: one terrain seed's crater and roughness parameters (``terrain._draw``);
* ``bc_init_64x2``, ``bc_init_256x3``: BC's initialisation program of 4 configurations
  (``bc.train``'s ``init``), Flax's default kernel initialiser against ``rng.lecun_normal``.

    python -m experiments.compile_draws [--rounds 3] [--out J.json]
"""

from __future__ import annotations

import argparse
import contextlib

from experiments.compile_pieces import compile_seconds, medians, report_start, write_report


@contextlib.contextmanager
def shaped_draws():
    """Within: ``excavator_jax.core.rng`` draws each array in its own shape (JAX's plain calls)."""
    import jax
    from flax import nnx

    from excavator_jax.core import rng

    saved = rng.uniform, rng.bernoulli, rng.lecun_normal
    rng.uniform = lambda key, shape, minval=0.0, maxval=1.0: jax.random.uniform(
        key, shape, minval=minval, maxval=maxval
    )
    rng.bernoulli = lambda key, p, shape: jax.random.bernoulli(key, p, shape)
    rng.lecun_normal = nnx.initializers.lecun_normal()
    try:
        yield
    finally:
        rng.uniform, rng.bernoulli, rng.lecun_normal = saved


def programs() -> dict:
    """Name → ``(lower, run)``: a program's fresh lowering and a call of it, for equal outputs."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from excavator_jax.agents.bc import train
    from excavator_jax.irl import synthetic
    from excavator_jax.sim import terrain

    key = jax.random.key(0)
    data = dataclasses.replace(synthetic.SyntheticConfig(), episodes=64)
    draw_terrain = jax.jit(terrain._draw, static_argnums=1)
    out = {
        "synthetic": (
            lambda: synthetic._draw_distances.lower(key, data),
            lambda: synthetic._draw_distances(key, data),
        ),
        "terrain": (
            lambda: draw_terrain.lower(7, terrain.TerrainConfig()),
            lambda: draw_terrain(7, terrain.TerrainConfig()),
        ),
    }
    for width, depth in ((64, 2), (256, 3)):
        shape = train._Shape(18, width, depth, 256, 8, 512)
        g = 4
        args = (jax.random.split(key, g), jnp.full((g,), 1e-3), jnp.zeros(18), jnp.ones(18))

        def init_fn(shape=shape):
            # A new function each time: the two forms must not share a traced program.
            return jax.jit(jax.vmap(train._make_init_fn(shape), in_axes=(0, 0, None, None)))

        out[f"bc_init_{width}x{depth}"] = (
            lambda f=init_fn, a=args: f().lower(*a),
            lambda f=init_fn, a=args: f()(*a),
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    report = report_start(0, args.rounds)
    del report["episodes"]
    import jax
    import jax.numpy as jnp
    import numpy as np

    def outputs(run):
        jax.clear_caches()  # a fresh trace, with the draws in force now
        leaves = jax.tree.leaves(run())
        keys = lambda x: jnp.issubdtype(x.dtype, jax.dtypes.prng_key)
        return [np.asarray(jax.random.key_data(x) if keys(x) else x) for x in leaves]

    report["programs"] = {}
    for name, (lower, run) in programs().items():
        times = {"shaped": [], "flat": []}
        for _ in range(args.rounds):
            with shaped_draws():
                times["shaped"].append(compile_seconds(lower))
            times["flat"].append(compile_seconds(lower))
        with shaped_draws():
            shaped = outputs(run)
        flat = outputs(run)
        entry = {form: medians(runs) for form, runs in times.items()}
        entry["cpu_ratio"] = round(entry["shaped"]["cpu_s"] / entry["flat"]["cpu_s"], 2)
        entry["equal"] = all(np.array_equal(a, b) for a, b in zip(shaped, flat, strict=True))
        report["programs"][name] = entry
        print(
            f"{name:14s} cpu shaped {entry['shaped']['cpu_s']:5.2f} s, flat "
            f"{entry['flat']['cpu_s']:5.2f} s ({entry['cpu_ratio']}x), equal {entry['equal']}",
            flush=True,
        )
    write_report(report, args.out)


if __name__ == "__main__":
    main()
