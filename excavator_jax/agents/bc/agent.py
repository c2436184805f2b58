"""The BC agent: a trained network acting in the environment, its weights as data."""

from __future__ import annotations

import dataclasses
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from excavator_jax.agents.bc.checkpoint import INPUTS, bc_inputs, load_bc
from excavator_jax.agents.bc.model import MLP, NUM_ACTIONS, ObsStat
from excavator_jax.agents.policy import Policy, carry_context, decode, greedy_flags
from excavator_jax.core.errors import InputError
from excavator_jax.irl import features
from excavator_jax.irl.dataset import OBJECTS
from excavator_jax.irl.features import LookaheadConfig
from excavator_jax.sim.env import OBS_SIZE, Env, State, default_env

__all__ = [
    "BCAct",
    "bc_action_fn",
    "bc_greedy",
    "bc_logits",
    "bc_policy",
    "bc_sample",
    "bc_template",
    "lookahead_inputs",
]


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
def lookahead_inputs(spatial: jax.Array, temporal: jax.Array) -> jax.Array:
    """The input vector of a ``bc_features`` network: every action's spatial and temporal
    lookahead distances, ``(..., A, K)`` each, flattened to ``(..., 2 * A * K)`` (a NumPy array
    for NumPy arrays: a layout, exact either way, with no program to compile on the host)."""
    host = isinstance(spatial, np.ndarray) and isinstance(temporal, np.ndarray)
    both = (np if host else jnp).stack([spatial, temporal], axis=-3)  # (..., 2, A, K)
    return both.reshape(both.shape[:-3] + (-1,))


@dataclasses.dataclass(frozen=True)
class BCAct:
    """``act_fn`` of the BC agent: ``(weights, carry, state, key) -> (action, carry)``.

    The network's graph definition and what it reads are static; its weights (the policy's
    ``weights``) and each episode's ``greedy`` flag (its context) are traced, so every checkpoint
    of one shape shares one compiled rollout under either decoding. With ``lookahead`` set the network reads the lookahead features of the state (the
    IRL agent's inputs) instead of the observation.
    """

    graphdef: nnx.GraphDef
    env: Env | None = None
    lookahead: LookaheadConfig | None = None

    def __call__(self, weights, carry, state: State, key: jax.Array):
        if self.lookahead is None:
            inputs = state.obs
        else:
            spatial, temporal = features.lookahead(
                self.env, state.data.qpos, state.scenario, state.t, self.lookahead, arm=state.data
            )
            inputs = lookahead_inputs(spatial, temporal)
        logits = bc_logits(self.graphdef, weights, inputs, state.allowed)
        return decode(key, logits, state.allowed, carry["greedy"]), carry


class _Reads(NamedTuple):
    """What a BC network of one input kind reads: the environment and lookahead it needs (None
    for the observation), its input size, the size's name and the agent's name."""

    env: Env | None
    lookahead_config: LookaheadConfig | None
    size: int
    what: str
    name: str


def _reads(inputs: str, env: Env | None, lookahead_config: LookaheadConfig | None) -> _Reads:
    if inputs == "lookahead":
        env, lookahead_config = env or default_env(), lookahead_config or LookaheadConfig()
        return _Reads(
            env, lookahead_config, 2 * NUM_ACTIONS * len(OBJECTS), "lookahead", "bc_features"
        )
    return _Reads(None, None, OBS_SIZE, "observation", "bc")


def _bc_agent(model: MLP, reads: _Reads, flags, label: str) -> Policy:
    graphdef, weights = nnx.split(model)
    act = BCAct(graphdef, reads.env, reads.lookahead_config)
    contexts = {"greedy": flags}
    return Policy(
        reads.name, carry_context, act, weights=weights, contexts=contexts, decoding=label
    )


def bc_template(
    width: int,
    depth: int,
    *,
    inputs: str = "obs",
    env: Env | None = None,
    lookahead_config: LookaheadConfig | None = None,
    placeholder: bool = False,
) -> Policy:
    """An untrained BC network of one shape: of the same family as every checkpoint of that
    shape and ``inputs`` (``bc_policy``, with the same ``env`` and ``lookahead_config``), so it
    stands for networks not trained yet in a ``policy.SharedProgram``.

    Args:
      inputs: what the network reads, one of ``checkpoint.INPUTS``: ``"obs"`` (the paper's BC)
        or ``"lookahead"`` (``bc_features``).
      placeholder: zero weights (unit observation statistics: every logit 0) instead of the
        network's random initialisation, made without compiling anything. For a member that
        only holds a place in a shared program until trained weights replace its own (the
        random initialisation compiles a few programs per layer shape, about a second each on
        a CPU).
    """
    if inputs not in INPUTS:
        raise InputError(
            f"bc_template: inputs: expected one of {', '.join(INPUTS)}, got {inputs!r}"
        )
    reads = _reads(inputs, env, lookahead_config)

    def build() -> MLP:
        return MLP(reads.size, width=width, depth=depth, rngs=nnx.Rngs(0), num_actions=NUM_ACTIONS)

    if not placeholder:
        return _bc_agent(build(), reads, *greedy_flags("greedy", 1))
    graphdef, shapes = nnx.split(nnx.eval_shape(build))

    def fill(variable: nnx.Variable) -> nnx.Variable:
        value = np.ones if isinstance(variable, ObsStat) else np.zeros
        return variable.replace(value(variable.shape, variable.dtype))

    weights = jax.tree.map(fill, shapes, is_leaf=lambda x: isinstance(x, nnx.Variable))
    return _bc_agent(nnx.merge(graphdef, weights), reads, *greedy_flags("greedy", 1))


def bc_policy(
    directory: str,
    *,
    greedy: bool | None = None,
    decoding: str | None = None,
    env: Env | None = None,
    lookahead_config: LookaheadConfig | None = None,
    episode_greedy=None,
):
    """The BC agent of a checkpoint folder as a ``Policy``.

    Args:
      directory: a checkpoint folder (``save_bc``, ``excavator-jax train-bc``).
      greedy: shorthand for ``decoding="greedy"`` (True) or ``"sample"`` (False).
      decoding: ``"greedy"`` (the default: argmax of the masked logits, the usual way to deploy
        behaviour cloning) or ``"sample"`` (a draw from their softmax).
      env: the environment, for a network that reads lookahead features (the default one if
        None).
      lookahead_config: the lookahead such a network reads (closed-form kinematics by default).
      episode_greedy: instead of ``decoding``, ``(K,)`` bool: episode ``i`` decodes greedily
        when ``episode_greedy[i % K]``.
    """
    if decoding is None:
        decoding = "sample" if greedy is False else "greedy"
    count = 1 if episode_greedy is None else np.size(episode_greedy)
    flags, label = greedy_flags(decoding, count, episode_greedy)
    reads = _reads(bc_inputs(directory), env, lookahead_config)
    model, _ = load_bc(directory)
    shape = (int(model.obs_mean[...].shape[-1]), int(model.head.out_features))
    if shape != (reads.size, NUM_ACTIONS):
        raise InputError(
            f"{os.path.join(directory, 'config.json')}: a model of {shape[0]} input features "
            f"and {shape[1]} actions, expected {reads.size} {reads.what} features and {NUM_ACTIONS}"
        )
    return _bc_agent(model, reads, flags, label)
