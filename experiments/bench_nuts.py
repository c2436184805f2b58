"""Benchmark: NUTS on the modular-IRL likelihood of a synthetic feature dataset.

40 episodes x 50 steps (about 2,000 valid timesteps) x 7 actions x 2 modules; 4 chains x (500
warm-up + 1,000 draws). Reports medians over repeats of the compile time (ahead-of-time
``lower().compile()`` of warm-up and sampling) and the sampling time (warm-up + draws, compiled),
plus the time of one log-density gradient measured inside a jitted ``lax.scan``.

Run from the repository root::

    python -m experiments.bench_nuts [--repeats 3] [--chain-method map|vmap] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp

from excavator_jax.dataset import FeatureDataset
from excavator_jax.inference import fit_nuts, log_posterior_fn, to_unconstrained
from excavator_jax.likelihood import design_tensor
from excavator_jax.modules import default_modules
from excavator_jax.synthetic import SyntheticConfig, synthetic_dataset


@dataclass(frozen=True)
class BenchConfig:
    """What to time. Sizes are the BRIEF's (section 5) reference problem."""

    episodes: int = 40
    steps: int = 50
    chains: int = 4
    warmup: int = 500
    samples: int = 1000
    repeats: int = 3
    grad_evals: int = 2000
    chain_method: str = "map"
    seed: int = 0
    r: tuple[float, ...] = (0.3, 0.7)
    gamma: tuple[float, ...] = (0.6, 0.8)
    eta: float = 0.1


def make_dataset(config: BenchConfig) -> FeatureDataset:
    theta = {"r": jnp.array(config.r), "gamma": jnp.array(config.gamma), "eta": config.eta}
    synth = SyntheticConfig(episodes=config.episodes, steps=config.steps)
    return synthetic_dataset(jax.random.key(config.seed), theta, default_modules(), synth)


def make_grad_benchmark(config: BenchConfig, dataset: FeatureDataset) -> Callable[[], float]:
    """Returns ``f() -> seconds per value-and-gradient`` of the log posterior (one chain)."""
    logdensity = log_posterior_fn(design_tensor(dataset))
    position = to_unconstrained({"r": jnp.array(config.r), "gamma": jnp.array(config.gamma)})
    value_and_grad = jax.value_and_grad(logdensity)

    @jax.jit
    def loop(position):
        def body(carry, _):
            # Feed the gradient back (scaled to nothing) so XLA cannot hoist the work.
            moved = jax.tree.map(lambda p, g: p + 1e-9 * g, position, carry)
            value, grad = value_and_grad(moved)
            return grad, value

        zeros = jax.tree.map(jnp.zeros_like, position)
        return jax.lax.scan(body, zeros, None, length=config.grad_evals)

    jax.block_until_ready(loop(position))

    def run() -> float:
        start = time.perf_counter()
        jax.block_until_ready(loop(position))
        return (time.perf_counter() - start) / config.grad_evals

    return run


def make_nuts_benchmark(config: BenchConfig, dataset: FeatureDataset) -> Callable[[int], dict]:
    """Returns ``f(seed) -> {"compile", "sampling", "total", ...}`` for one full fit."""

    def run(seed: int) -> dict:
        result = fit_nuts(
            dataset,
            chains=config.chains,
            warmup=config.warmup,
            samples=config.samples,
            seed=seed,
            progress=False,
            chain_method=config.chain_method,
        )
        return {
            **result.timing,
            "rhat_max": result.diagnostics["rhat_max"],
            "ess_bulk_min": result.diagnostics["ess_bulk_min"],
            "divergences": result.diagnostics["divergences"],
        }

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=BenchConfig.repeats)
    parser.add_argument("--chain-method", default=BenchConfig.chain_method, choices=("map", "vmap"))
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args()
    config = BenchConfig(repeats=args.repeats, chain_method=args.chain_method)

    dataset = make_dataset(config)
    timesteps = int(dataset.valid.sum())
    grad = make_grad_benchmark(config, dataset)
    grad_s = statistics.median(grad() for _ in range(3))
    nuts = make_nuts_benchmark(config, dataset)
    runs = [nuts(seed) for seed in range(config.repeats)]
    median = {k: statistics.median(r[k] for r in runs) for k in ("compile", "sampling", "total")}
    report = {
        "config": asdict(config),
        "timesteps": timesteps,
        "devices": [str(d) for d in jax.devices()],
        "grad_us": grad_s * 1e6,
        "median_s": median,
        "runs": runs,
    }
    print(
        f"{timesteps} timesteps x 7 actions x 2 modules, {config.chains} chains x "
        f"({config.warmup} + {config.samples}), chains by {config.chain_method}, "
        f"{config.repeats} repeats"
    )
    print(f"  log-density value+gradient: {grad_s * 1e6:.0f} us (one chain, in a scan)")
    print(
        f"  median compile {median['compile']:.2f} s, sampling {median['sampling']:.2f} s, "
        f"total {median['total']:.2f} s"
    )
    for i, r in enumerate(runs):
        print(
            f"  run {i}: compile {r['compile']:.2f} s, sampling {r['sampling']:.2f} s, total "
            f"{r['total']:.2f} s, rhat_max {r['rhat_max']:.3f}, ess_bulk_min "
            f"{r['ess_bulk_min']:.0f}, divergences {r['divergences']}"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
