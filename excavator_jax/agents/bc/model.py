"""The BC network: an MLP from one observation (or feature vector) to masked action logits.

Actions the environment masks out get ``likelihood.MASKED_LOGIT``, so neither the training loss
nor the greedy or sampled action ever puts mass on them. Dropout is written by hand so that its
rate can be a traced array (one compiled program for a grid of rates).
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
from flax import nnx

from excavator_jax.core import rng
from excavator_jax.irl.likelihood import masked_logits as _masked_logits
from excavator_jax.sim.env import NUM_ACTIONS

__all__ = ["MLP", "NUM_ACTIONS", "ObsStat", "dropout", "masked_logits"]


class ObsStat(nnx.Variable):
    """Non-trainable observation statistic (mean or std); carried by checkpoints, never updated."""


def dropout(x: jax.Array, rate: jax.Array | float, key: jax.Array | None) -> jax.Array:
    """Inverted dropout whose rate may be a traced array (``nnx.Dropout`` needs a Python float).

    Args:
      x: Activations, any shape.
      rate: Scalar drop probability in ``[0, 1)``; may be traced (vmapped over configurations).
      key: PRNG key, or ``None`` for evaluation (identity).

    Returns:
      ``x`` with each entry zeroed with probability ``rate`` and the rest scaled by
      ``1 / (1 - rate)``; ``rate = 0`` keeps every entry (``uniform < 1`` always holds).
    """
    if key is None:
        return x
    keep_prob = 1.0 - rate
    keep = rng.bernoulli(key, keep_prob, x.shape)  # JAX's bits, less to compile
    return jnp.where(keep, x / keep_prob, 0.0)


def masked_logits(logits: jax.Array, mask: jax.Array | None) -> jax.Array:
    """``likelihood.masked_logits``, or ``logits`` unchanged when ``mask`` is None."""
    return logits if mask is None else _masked_logits(logits, mask)


class MLP(nnx.Module):
    """Observation -> masked action logits.

    ``(obs - mean) / std``, then ``depth`` hidden layers ``Linear(width) -> ReLU -> dropout``,
    then ``Linear(NUM_ACTIONS)``. The normalisation statistics are ``ObsStat`` variables (not
    ``nnx.Param``), so the optimiser leaves them alone and a checkpoint carries them.

    Args:
      in_features: ``D``, observation features.
      width: Units per hidden layer.
      depth: Number of hidden layers.
      rngs: Initialisation randomness (``params`` stream).
      obs_mean: ``(D,)`` training mean; zeros when omitted.
      obs_std: ``(D,)`` training standard deviation; ones when omitted.
      num_actions: Output logits.
    """

    def __init__(
        self,
        in_features: int,
        *,
        width: int,
        depth: int,
        rngs: nnx.Rngs,
        obs_mean: jax.Array | None = None,
        obs_std: jax.Array | None = None,
        num_actions: int = NUM_ACTIONS,
    ):
        mean = jnp.zeros(in_features) if obs_mean is None else jnp.asarray(obs_mean)
        std = jnp.ones(in_features) if obs_std is None else jnp.asarray(obs_std)
        self.obs_mean = ObsStat(mean.astype(jnp.float32))
        self.obs_std = ObsStat(std.astype(jnp.float32))
        sizes = [in_features] + [width] * depth
        # Flax's default kernels (LeCun normal), drawn flat: the same weights, less to compile.
        linear = lambda a, b: nnx.Linear(a, b, kernel_init=rng.lecun_normal, rngs=rngs)
        self.hidden = nnx.List([linear(a, b) for a, b in itertools.pairwise(sizes)])
        self.head = linear(width, num_actions)

    def __call__(
        self,
        obs: jax.Array,
        mask: jax.Array | None = None,
        *,
        dropout_rate: jax.Array | float = 0.0,
        key: jax.Array | None = None,
    ) -> jax.Array:
        """Masked logits.

        Args:
          obs: ``(..., D)`` float.
          mask: ``(..., A)`` bool, or ``None`` for raw logits.
          dropout_rate: Scalar drop probability (training only; may be traced).
          key: PRNG key for dropout; ``None`` (the default) is evaluation mode, no dropout.

        Returns:
          ``(..., A)`` float32 logits, ``likelihood.MASKED_LOGIT`` where the mask is False.
        """
        x = (obs - self.obs_mean[...]) / self.obs_std[...]
        keys = [None] * len(self.hidden) if key is None else jax.random.split(key, len(self.hidden))
        for layer, k in zip(self.hidden, keys):
            x = dropout(jax.nn.relu(layer(x)), dropout_rate, k)
        return masked_logits(self.head(x), mask)
