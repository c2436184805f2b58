"""Seconds per gradient evaluation on the real fit's log density: where BlackJAX's NUTS pays
more than a bare loop.

In one process, alternating, ``--pairs`` times (medians printed, µs per gradient evaluation):

* ``density_traced`` / ``density_closed``: the density's ``value_and_grad`` in a scan of 5,000
  evaluations, the design a traced argument (as the library's fits pass it) or a constant of
  the program (as the bench's two sides close over it);
* ``library_block``: one sampling block of the library's sampler (``inference.build_sampler``,
  the design traced), from states its warm-up tuned;
* ``bare_scan``: a ``lax.scan`` of ``blackjax.nuts`` steps from the same states and parameters,
  closing over the design, recording the same per-draw statistics;
* ``numpyro_run``: the bench's NumPyro side (warm-up and draws, closing over the design) over
  its leapfrog steps.

    python -m experiments.nuts_per_gradient [--pairs 7]
"""

from __future__ import annotations

import argparse
import json
import time

import blackjax
import jax
import numpy as np

from excavator_jax.irl import inference
from excavator_jax.studies.bench import nuts as bench


def _value_and_grad_loop(logdensity, length: int):
    def loop(position, design):
        value_and_grad = jax.value_and_grad(lambda p: logdensity(p, design))

        def body(p, _):
            value, grad = value_and_grad(p)
            return jax.tree.map(lambda a, b: a + 1e-6 * b, p, grad), value

        return jax.lax.scan(body, position, None, length=length)[1]

    return loop


def _bare_scan(logdensity, design, samples: int):
    def run(keys, states, parameters):
        def one(args):
            key, state, p = args
            kernel = blackjax.nuts(lambda x: logdensity(x, design), **p)

            def body(s, k):
                s, info = kernel.step(k, s)
                stats = (info.is_divergent, info.acceptance_rate, info.energy, s.logdensity)
                return s, (s.position, info.num_integration_steps, stats)

            return jax.lax.scan(body, state, jax.random.split(key, samples))[1]

        return jax.lax.map(one, (keys, states, parameters))

    return run


def _timed(fn, *args) -> tuple[float, object]:
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return time.perf_counter() - start, out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=7)
    args = parser.parse_args(argv)
    config = bench.NutsConfig()
    design, starts = bench.fit_density(config)
    logdensity = inference.log_posterior_fn(None)
    length = 5000
    start = jax.tree.map(lambda x: x[0], starts)
    loop = _value_and_grad_loop(logdensity, length)
    traced = jax.jit(loop).lower(start, design).compile()
    closed = jax.jit(lambda p: loop(p, design)).lower(start).compile()

    sampler = inference.build_sampler(
        logdensity, starts, design, warmup=config.warmup, samples=config.samples
    )
    keys = jax.random.split(jax.random.key(config.seed), config.chains)
    states, parameters, _ = jax.block_until_ready(sampler.warmup(keys, starts, design))
    bare = jax.jit(_bare_scan(logdensity, design, config.samples))
    bare = bare.lower(keys, states, parameters).compile()

    numpyro = bench.make_numpyro_nuts(
        lambda p: logdensity(p, design), config.warmup, config.samples, statistics=True
    )
    numpyro = numpyro.lower(keys, starts).compile()

    names = ("density_traced", "density_closed", "library_block", "bare_scan", "numpyro_run")
    times = {k: [] for k in names}
    for pair in range(args.pairs):
        times["density_traced"].append(_timed(traced, start, design)[0] / length)
        times["density_closed"].append(_timed(closed, start)[0] / length)
        block_keys = jax.random.split(jax.random.key(100 + pair), config.chains)
        seconds, (_, rows) = _timed(sampler.sample, block_keys, states, parameters, design)
        times["library_block"].append(seconds / int(np.sum(rows.num_integration_steps)))
        seconds, out = _timed(bare, block_keys, states, parameters)
        times["bare_scan"].append(seconds / int(np.sum(out[1])))
        seconds, (_, stats) = _timed(numpyro, block_keys, starts)
        times["numpyro_run"].append(seconds / int(np.sum(stats["num_steps"])))
    record = {k: 1e6 * float(np.median(v)) for k, v in times.items()}
    record["pairs"] = args.pairs
    print(json.dumps(record, indent=2))
    return record


if __name__ == "__main__":
    main()
