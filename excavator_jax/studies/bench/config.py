"""The bench's sizes and the agent it times: :class:`BenchConfig`, the quick sizes, θ.

Every comparison of the IRL agent runs the same agent: greedy ``argmax Q`` with the lookahead
horizon :data:`EVAL_HORIZON` and θ of the README's ``excavator-jax reproduce`` fit
(:data:`THETA`), so that the bench times the program a user's evaluation runs.
"""

from __future__ import annotations

import dataclasses

from excavator_jax.irl.likelihood import DESIGN_BUCKET
from excavator_jax.runs import evaluation
from excavator_jax.runs.pool import SLOTS
from excavator_jax.runs.rollout import MIN_SLOTS
from excavator_jax.studies.bench.nuts import NutsConfig

#: θ of the README's ``excavator-jax reproduce`` fit (posterior means, η sampled).
THETA = {"r": [0.20, 0.80], "gamma": [0.79, 0.964], "eta": 0.017}

#: The lookahead horizon (decisions) of ``eval_irl`` and of the scaling curve's episode points.
EVAL_HORIZON = 8


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Sizes of the comparisons.

    Attributes:
      episodes: LHS episodes of ``eval_irl``.
      repeats: timed runs per measurement (the median is reported), after a warm-up.
      seed: seed of the scenarios and of the samplers.
      chunk_size: the JAX side's episodes per jitted call (``evaluate``'s default).
      slots: the JAX side's episodes stepped in parallel within a call (``evaluate``'s default).
      env_episodes: episodes stepped together in ``env``.
      nuts: dataset and sampler sizes of ``nuts`` and ``nuts_fit`` (:class:`nuts.NutsConfig`).
      scaling_episodes: episode counts of the scaling curve.
      scaling_horizons: lookahead horizons (decisions) of the scaling curve.
      horizon_episodes: episodes per point of the horizon curve.
    """

    episodes: int = 1000
    repeats: int = 3
    seed: int = 0
    chunk_size: int = evaluation.CHUNK_SIZE
    slots: int = SLOTS
    env_episodes: int = 1024
    nuts: NutsConfig = NutsConfig()
    scaling_episodes: tuple[int, ...] = (100, 300, 1000, 3000, 10000)
    scaling_horizons: tuple[int, ...] = (2, 4, 8, 16)
    horizon_episodes: int = 300


def quick_config(seed: int = 0) -> BenchConfig:
    """Tiny sizes, every stage and output (for the tests): one compiled chunk shape throughout,
    the smallest ``evaluate`` gives (a queue of ``MIN_SLOTS``), which is the program of every
    small IRL evaluation (``excavator-jax evaluate`` of a few episodes, the quick study's); the
    NUTS designs padded to the fits' bucket, so the samplers are those of small fits."""
    return BenchConfig(
        episodes=8,
        repeats=3,
        seed=seed,
        chunk_size=MIN_SLOTS,
        slots=MIN_SLOTS,
        env_episodes=8,
        nuts=NutsConfig(
            episodes=4,
            steps=10,
            chains=2,
            warmup=30,
            samples=40,
            expert_episodes=2,
            styles=2,
            bucket=DESIGN_BUCKET,
        ),
        scaling_episodes=(8, 16),
        scaling_horizons=(8,),
        horizon_episodes=8,
    )


def config_for(quick: bool, seed: int, episodes: int | None = None) -> BenchConfig:
    """The default or the quick sizes, with the seed (and optionally the episodes) given."""
    config = quick_config(seed) if quick else BenchConfig(seed=seed)
    return config if episodes is None else dataclasses.replace(config, episodes=episodes)
