"""Synthetic feature datasets drawn from the modular policy itself, for calibration.

Recovering ``theta`` from demonstrations that the modular policy generated is a calibration test of
the likelihood and the sampler, not the paper's experiment (there the expert is not this model).
Distances are random rather than simulated, so these datasets need no simulator.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core import rng
from excavator_jax.irl.dataset import OBJECTS, FeatureDataset
from excavator_jax.irl.likelihood import design_tensor, log_policy
from excavator_jax.irl.modules import Module

__all__ = ["EPISODE_BUCKET", "SyntheticConfig", "synthetic_dataset"]

#: Episodes the distances are drawn for, a multiple of this (see ``synthetic_dataset``).
EPISODE_BUCKET = 64


@dataclass(frozen=True)
class SyntheticConfig:
    """Sizes and distance ranges of a synthetic dataset.

    Attributes:
      episodes: ``E``.
      steps: ``T``, timesteps per episode (the last ``min_pad`` may be padding).
      actions: ``A``.
      max_spatial: Spatial distances are uniform on ``[0, max_spatial]`` metres.
      max_temporal: Temporal distances are uniform on ``[0, max_temporal]`` decisions.
      mask_prob: Probability that an action is masked (the demonstrated one never is).
      max_pad: Each episode ends with a uniform ``0..max_pad`` padding steps (``valid = False``).
    """

    episodes: int = 40
    steps: int = 50
    actions: int = 7
    max_spatial: float = 5.0
    max_temporal: float = 8.0
    mask_prob: float = 0.2
    max_pad: int = 5


def synthetic_dataset(
    key: jax.Array,
    theta: dict[str, jax.Array],
    modules: Sequence[Module],
    config: SyntheticConfig = SyntheticConfig(),
) -> FeatureDataset:
    """Random distances and masks, actions drawn from the modular policy with ``theta``.

    Args:
      key: PRNG key.
      theta: ``{"r": (N,), "gamma": (N,), "eta": ()}``, the true ``theta``.
      modules: The ``N`` modules.
      config: Sizes and ranges.

    Returns:
      A :class:`FeatureDataset` of numpy arrays, shapes ``(E, T, A, K)`` etc. Every timestep keeps
      at least one allowed action; the demonstrated action is always allowed. (The draws are two
      jitted programs, an exception to the library's rule for a one-shot host utility: drawn op
      by op, each random draw of each shape compiles a small program of its own.)
    """
    e, t = config.episodes, config.steps
    # Drawn for a multiple of ``EPISODE_BUCKET`` episodes, the first ``e`` kept: JAX's random
    # draws of an array's first rows do not depend on how many rows follow, so the data are
    # those of ``e`` episodes, and sets that differ only in their episodes share a program.
    bucket = dataclasses.replace(config, episodes=-(-e // EPISODE_BUCKET) * EPISODE_BUCKET)
    k_act, drawn = _draw_distances(key, bucket)
    spatial, temporal, mask, valid = (np.asarray(x)[:e] for x in drawn)
    # Draw actions on the full grid (every row valid), then mark padding.
    placeholder = np.argmax(mask, axis=-1).astype(np.int32)  # an allowed action
    full = FeatureDataset(spatial, temporal, mask, placeholder, np.ones((e, t), bool))
    actions = _draw_actions(k_act, theta, design_tensor(full, modules)).reshape(e, t)
    return FeatureDataset(
        spatial=spatial, temporal=temporal, allowed=mask, actions=np.asarray(actions), valid=valid
    )


@functools.partial(jax.jit, static_argnums=1)
def _draw_distances(key, config):
    """The key of the actions and the distances, masks and padding of ``config``'s sizes."""
    e, t, a, k = config.episodes, config.steps, config.actions, len(OBJECTS)
    k_sp, k_tm, k_mask, k_act, k_pad = jax.random.split(key, 5)
    spatial = rng.uniform(k_sp, (e, t, a, k), maxval=config.max_spatial)
    temporal = rng.uniform(k_tm, (e, t, a, k), maxval=config.max_temporal)
    mask = rng.uniform(k_mask, (e, t, a)) >= config.mask_prob
    mask = mask.at[..., 0].set(mask[..., 0] | ~mask.any(-1))  # never an empty row
    pad = jax.random.randint(k_pad, (e,), 0, config.max_pad + 1)
    valid = jnp.arange(t)[None, :] < (t - pad)[:, None]
    return k_act, (spatial, temporal, mask, valid)


@jax.jit
def _draw_actions(key, theta, design):
    """One action per row of ``design`` from the modular policy with ``theta``."""
    return jax.random.categorical(key, log_policy(theta, design)).astype(jnp.int32)
