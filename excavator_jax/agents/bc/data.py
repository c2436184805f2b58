"""BC training data: the per-timestep contract, its validation, and the split by episode.

Data contract (per demonstrated timestep, ``N`` timesteps in all, ``D`` input features):

- ``obs``: ``(N, D)`` float, finite;
- ``actions``: ``(N,)`` int in ``0 .. NUM_ACTIONS - 1``, the demonstrated action;
- ``mask``: ``(N, NUM_ACTIONS)`` bool, the actions the environment allowed (the demonstrated
  action must be allowed);
- ``episode_ids``: ``(N,)`` int, the demonstration episode each timestep belongs to (at least two
  distinct episodes, so that some can be held out for validation).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from excavator_jax.agents.bc.model import NUM_ACTIONS
from excavator_jax.core.errors import InputError
from excavator_jax.core.host import to_device

__all__ = ["split_episodes"]

#: Standard deviations below this are treated as 1 when normalising (constant features).
_MIN_STD: float = 1e-6


class _Demos(NamedTuple):
    obs: np.ndarray  # (N, D) float32
    actions: np.ndarray  # (N,) int32
    mask: np.ndarray  # (N, A) bool
    episode_ids: np.ndarray  # (N,) int64


def _validate(obs, actions, mask, episode_ids) -> _Demos:
    """Check the data contract; raise ``InputError`` naming the offending field."""
    obs = np.asarray(obs)
    actions = np.asarray(actions)
    mask = np.asarray(mask)
    episode_ids = np.asarray(episode_ids)
    if obs.ndim != 2 or obs.shape[0] == 0 or obs.shape[1] == 0:
        raise InputError(f"obs: expected a non-empty (N, D) array, got shape {obs.shape}")
    if not np.issubdtype(obs.dtype, np.floating):
        raise InputError(f"obs: expected a float array, got dtype {obs.dtype}")
    if not np.all(np.isfinite(obs)):
        raise InputError(f"obs: {np.size(obs) - np.isfinite(obs).sum()} entries are NaN or inf")
    n = obs.shape[0]
    if actions.shape != (n,):
        raise InputError(f"actions: expected shape ({n},), got {actions.shape}")
    if not np.issubdtype(actions.dtype, np.integer):
        raise InputError(f"actions: expected an integer array, got dtype {actions.dtype}")
    if actions.min() < 0 or actions.max() >= NUM_ACTIONS:
        raise InputError(
            f"actions: must lie in 0..{NUM_ACTIONS - 1}, got range "
            f"[{actions.min()}, {actions.max()}]"
        )
    if mask.shape != (n, NUM_ACTIONS):
        raise InputError(f"mask: expected shape ({n}, {NUM_ACTIONS}), got {mask.shape}")
    if mask.dtype != np.bool_:
        raise InputError(f"mask: expected a bool array, got dtype {mask.dtype}")
    masked_demo = ~mask[np.arange(n), actions]
    if masked_demo.any():
        first = int(np.flatnonzero(masked_demo)[0])
        raise InputError(
            f"mask: the demonstrated action is masked at {int(masked_demo.sum())} timesteps "
            f"(first: index {first}, action {int(actions[first])})"
        )
    if episode_ids.shape != (n,):
        raise InputError(f"episode_ids: expected shape ({n},), got {episode_ids.shape}")
    if not np.issubdtype(episode_ids.dtype, np.integer):
        raise InputError(f"episode_ids: expected an integer array, got dtype {episode_ids.dtype}")
    if np.unique(episode_ids).size < 2:
        raise InputError(
            "episode_ids: need at least 2 distinct episodes to hold some out for validation"
        )
    return _Demos(
        obs.astype(np.float32), actions.astype(np.int32), mask, episode_ids.astype(np.int64)
    )


def split_episodes(episode_ids, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic train/validation split by episode.

    Args:
      episode_ids: ``(N,)`` int.
      val_fraction: Fraction of distinct episodes to hold out (rounded, at least 1, at most all
        but one).
      seed: Seeds the permutation of the sorted distinct episode ids.

    Returns:
      ``(train_idx, val_idx)``: int arrays of timestep indices, each in increasing order.
    """
    episode_ids = np.asarray(episode_ids)
    episodes = np.unique(episode_ids)
    if episodes.size < 2:
        raise InputError("episode_ids: need at least 2 distinct episodes for a validation split")
    n_val = int(np.clip(round(val_fraction * episodes.size), 1, episodes.size - 1))
    val_episodes = np.random.default_rng(seed).permutation(episodes)[:n_val]
    is_val = np.isin(episode_ids, val_episodes)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


class _Split(NamedTuple):
    """Device arrays of the training and validation timesteps."""

    train_obs: jax.Array  # (N_train, D) float32
    train_actions: jax.Array  # (N_train,) int32
    train_mask: jax.Array  # (N_train, A) bool
    val_obs: jax.Array  # (N_val, D) float32
    val_actions: jax.Array  # (N_val,) int32
    val_mask: jax.Array  # (N_val, A) bool


class _Prepared(NamedTuple):
    split: _Split
    obs_mean: jax.Array  # (D,) float32
    obs_std: jax.Array  # (D,) float32
    n_train: int
    n_val: int


def _prepare(demos: _Demos, val_fraction: float, seed: int) -> _Prepared:
    train_idx, val_idx = split_episodes(demos.episode_ids, val_fraction, seed)
    train_obs = demos.obs[train_idx]
    mean = train_obs.mean(0)
    std = train_obs.std(0)
    std = np.where(std < _MIN_STD, 1.0, std)
    split = _Split(
        *(
            to_device(a)
            for a in (
                train_obs,
                demos.actions[train_idx],
                demos.mask[train_idx],
                demos.obs[val_idx],
                demos.actions[val_idx],
                demos.mask[val_idx],
            )
        )
    )
    return _Prepared(split, to_device(mean), to_device(std), train_idx.size, val_idx.size)
