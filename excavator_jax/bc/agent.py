"""The BC agent: a trained network acting in the environment, its weights as data."""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
from flax import nnx

from excavator_jax.bc.checkpoint import load_bc
from excavator_jax.bc.model import MLP, NUM_ACTIONS
from excavator_jax.env import OBS_SIZE, State
from excavator_jax.errors import InputError
from excavator_jax.policy import Policy, check_decoding, decode, no_memory

__all__ = ["BCAct", "bc_action_fn", "bc_greedy", "bc_logits", "bc_policy", "bc_sample"]


def bc_logits(graphdef: nnx.GraphDef, state: nnx.State, obs: jax.Array, mask: jax.Array):
    """Eval-mode masked logits, a pure function of arrays (jit- and vmap-able).

    Args:
      graphdef, state: ``nnx.split(model)``.
      obs: ``(..., D)`` float.
      mask: ``(..., A)`` bool.

    Returns:
      ``(..., A)`` float32, ``MASKED_LOGIT`` at disallowed actions.
    """
    return nnx.merge(graphdef, state)(obs, mask)


def bc_greedy(graphdef: nnx.GraphDef, state: nnx.State, obs: jax.Array, mask: jax.Array):
    """Greedy allowed action: ``(...,)`` int32 (0 if every action is masked)."""
    return jnp.argmax(bc_logits(graphdef, state, obs, mask), axis=-1).astype(jnp.int32)


def bc_sample(
    rng_key: jax.Array,
    graphdef: nnx.GraphDef,
    state: nnx.State,
    obs: jax.Array,
    mask: jax.Array,
    temperature: float = 1.0,
):
    """Action drawn from the softmax of the masked logits / ``temperature``: ``(...,)`` int32.

    Masked actions have probability exactly 0 (``exp(MASKED_LOGIT)`` underflows).
    """
    logits = bc_logits(graphdef, state, obs, mask) / temperature
    return jax.random.categorical(rng_key, logits, axis=-1).astype(jnp.int32)


def bc_action_fn(model: MLP, *, sample: bool = False):
    """A policy closure over the split model (not jitted; jit or vmap it as you need).

    Returns:
      ``action_fn(obs, mask) -> action`` (greedy), or with ``sample=True``
      ``action_fn(rng_key, obs, mask) -> action``; shapes as ``bc_greedy`` / ``bc_sample``.
    """
    graphdef, state = nnx.split(model)
    if sample:
        return lambda rng_key, obs, mask: bc_sample(rng_key, graphdef, state, obs, mask)
    return lambda obs, mask: bc_greedy(graphdef, state, obs, mask)


#: A four-configuration grid for quick runs (same stages and outputs as the paper grid).
@dataclasses.dataclass(frozen=True)
class BCAct:
    """``act_fn`` of the BC agent: ``(weights, carry, state, key) -> (action, carry)``.

    The network's graph definition and the decoding are static; its weights (the policy's
    ``params``) are traced, so every checkpoint of one shape shares one compiled rollout.
    """

    graphdef: nnx.GraphDef
    decoding: str

    def __call__(self, weights, carry, state: State, key: jax.Array):
        logits = bc_logits(self.graphdef, weights, state.obs, state.mask)
        return decode(self.decoding, key, logits, state.mask), carry


def bc_policy(directory: str, *, greedy: bool | None = None, decoding: str | None = None):
    """The BC agent of a checkpoint folder as a ``Policy``.

    Args:
      directory: a checkpoint folder (``save_bc``, ``excavator-jax train-bc``).
      greedy: shorthand for ``decoding="greedy"`` (True) or ``"sample"`` (False).
      decoding: ``"greedy"`` (the default: argmax of the masked logits, the usual way to deploy
        behaviour cloning) or ``"sample"`` (a draw from their softmax).
    """
    if decoding is None:
        decoding = "sample" if greedy is False else "greedy"
    decoding = check_decoding(decoding)
    model, _ = load_bc(directory)
    shape = (int(model.obs_mean[...].shape[-1]), int(model.head.out_features))
    if shape != (OBS_SIZE, NUM_ACTIONS):
        raise InputError(
            f"{os.path.join(directory, 'config.json')}: a model of {shape[0]} observation "
            f"features and {shape[1]} actions, expected {OBS_SIZE} and {NUM_ACTIONS}"
        )
    graphdef, weights = nnx.split(model)
    return Policy("bc", no_memory, BCAct(graphdef, decoding), params=weights, decoding=decoding)
