"""The policy interface every agent implements: random, expert, human, modular IRL, BC.

A ``Policy`` is a pair of pure functions over one episode (``vmap`` them for batches) and the
data they run on:

* ``init_fn(weights, state, key, context) -> carry``: per-episode memory (``()`` for memoryless
  policies; a warm start for a planner; the episode's θ for the IRL agent);
* ``act_fn(weights, carry, state, key) -> (action, carry)``: the action (an int32 index into
  ``env.ACTIONS``), chosen among the state's allowed actions (``state.allowed``), and the updated
  memory;
* ``weights``: a pytree every episode shares (a network's weights), or ``None``;
* ``contexts``: a pytree whose leaves have a leading axis ``K`` (θ of several agents, posterior
  draws, demonstrator styles), or ``None``; episode ``i`` of a run receives ``contexts[i % K]``
  as its ``context``.

An ``init_fn`` or ``act_fn`` with a ``batched`` attribute batches itself (:func:`vmap_init`,
:func:`vmap_act`): the rollouts call that over the episodes instead of vmapping it.

``weights`` and ``contexts`` are *traced* arguments of the compiled rollout; only the two
functions (and the environment) are static. So an agent compiles once per program, whatever its
weights, its θ or how many θ it carries, provided its functions compare equal: the library's
agents build them as frozen dataclasses with ``__call__`` (``modular.IRLAct``), so two agents of the
same settings share one compiled rollout.

Every policy sees the same action mask, the environment's (``env.action_mask(state)``).
Policies that choose by a score decode it with :func:`decode`: ``"greedy"`` takes the best
allowed action, ``"sample"`` draws from the softmax over the allowed actions. The decoding is
data too: each episode's context carries a bool ``greedy`` (:func:`greedy_flags`), so both
decodings of an agent run one compiled program, and one call may mix them
(``decoding="per_episode"``, :data:`PER_EPISODE`: each episode its own flag).

Agents of different families (the IRL agent and BC, whose functions differ) can still run one
compiled rollout as members of a :class:`SharedProgram`: which member acts is data as well.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core.errors import InputError
from excavator_jax.core.host import to_device
from excavator_jax.core.names import DECODINGS
from excavator_jax.irl.likelihood import masked_logits
from excavator_jax.sim.env import NOOP, NUM_ACTIONS, State

__all__ = [
    "DECODINGS",
    "PER_EPISODE",
    "Policy",
    "SharedProgram",
    "carry_context",
    "check_decoding",
    "decode",
    "greedy_flags",
    "masked_argmax",
    "masked_sample",
    "no_memory",
    "num_contexts",
    "random_policy",
]

#: The decoding label of a policy whose episodes each have their own ``greedy`` flag.
PER_EPISODE = "per_episode"


class Policy(NamedTuple):
    """A named pair of pure functions and the data they run on; see the module docstring.

    Attributes:
      name: what the outputs call the agent (``"irl"``, ``"bc"``, ``"expert"``, ...).
      init_fn: ``(weights, state, key, context) -> carry``.
      act_fn: ``(weights, carry, state, key) -> (action, carry)``.
      weights: pytree shared by every episode, or None.
      contexts: pytree with leading axis ``K``, episode ``i`` gets ``contexts[i % K]``; or None.
      decoding: ``"greedy"``, ``"sample"``, or another word for a policy with its own rule
        (the expert's ``"boltzmann"``); reported with every evaluation.
      act_block: the rollouts vectorise ``act_fn`` over this many episodes at a time (a loop
        over blocks), or over all of them at once (None). Results do not depend on it; an act
        with a large working set per episode (the expert's plans) runs faster in blocks that
        stay in the CPU's caches.
    """

    name: str
    init_fn: Callable[..., Any]
    act_fn: Callable[..., tuple[jax.Array, Any]]
    weights: Any = None
    contexts: Any = None
    decoding: str = "sample"
    act_block: int | None = None


def vmap_init(init_fn):
    """``init_fn`` over a batch of episodes: its own ``batched`` where it has one (an init
    that batches itself: the IRL agent's path fields, one scenario after the other), else
    vmapped."""
    batched = getattr(init_fn, "batched", None)
    return batched if batched is not None else jax.vmap(init_fn, in_axes=(None, 0, 0, 0))


def vmap_act(act_fn, block: int | None = None):
    """``act_fn`` over a batch of episodes: vmapped at once (``block`` None), or ``block``
    episodes at a time (``Policy.act_block``).

    In blocks, the unfinished episodes go first and a block of finished ones is skipped whole
    (``lax.cond``): its episodes get ``NOOP`` and keep their carry, which is all a rollout
    keeps of a finished episode. So the last decisions of a pool whose slots are emptying,
    and its first while they fill, cost only their live episodes.
    """
    batched = getattr(act_fn, "batched", None)
    if batched is not None:  # an act that batches itself (a SharedProgram's members, each its way)
        return batched
    act = jax.vmap(act_fn, in_axes=(None, 0, 0, 0))
    if block is None:
        return act

    def blocked(weights, carries, states, keys):
        n = keys.shape[0]
        size = min(int(block), n)
        count = -(-n // size)
        order = jnp.argsort(states.done, stable=True)  # live episodes first
        order = jnp.concatenate([order, jnp.broadcast_to(order[-1:], (count * size - n,))])
        split = lambda x: x[order].reshape((count, size) + x.shape[1:])

        def one(x):
            c, s, k = x
            run = lambda _: act(weights, c, s, k)
            shapes = jax.eval_shape(run, None)
            kept = jax.tree.map(lambda a, like: a.astype(like.dtype), c, shapes[1])
            skip = lambda _: (jnp.full(size, NOOP, shapes[0].dtype), kept)
            return jax.lax.cond(jnp.all(s.done), skip, run, None)

        out = jax.lax.map(one, jax.tree.map(split, (carries, states, keys)))
        # Back to the episodes' order (the padding's duplicates dropped).
        back = jnp.zeros(n, jnp.int32).at[order[:n]].set(jnp.arange(n, dtype=jnp.int32))
        return jax.tree.map(lambda y: y.reshape((count * size,) + y.shape[2:])[back], out)

    return blocked


def num_contexts(policy: Policy) -> int | None:
    """``K``, the number of contexts a policy carries, or None without contexts."""
    leaves = jax.tree.leaves(policy.contexts)
    return int(leaves[0].shape[0]) if leaves else None


def check_decoding(decoding: str) -> str:
    """``decoding`` if it is one of :data:`DECODINGS`, else an ``InputError`` naming them."""
    if decoding not in DECODINGS:
        raise InputError(f"decoding: expected one of {', '.join(DECODINGS)}, got {decoding!r}")
    return decoding


def greedy_flags(decoding: str, count: int, episode_greedy=None) -> tuple[jax.Array, str]:
    """The contexts' ``greedy`` flags of a policy with ``count`` contexts, and its decoding label.

    Args:
      decoding: ``"greedy"`` or ``"sample"``, for every episode.
      count: ``K``, the policy's number of contexts.
      episode_greedy: instead, one flag per context (``(K,)`` bool, or a bool for all).

    Returns:
      ``((K,) bool, label)``: the label is ``decoding``, or ``"per_episode"`` for mixed flags.
    """
    if episode_greedy is None:
        decoding = check_decoding(decoding)
        return to_device(np.full((count,), decoding == "greedy")), decoding
    flags = np.broadcast_to(np.asarray(episode_greedy, bool), (count,))
    label = PER_EPISODE if flags.any() and not flags.all() else DECODINGS[0 if flags.all() else 1]
    return to_device(flags), label


def masked_sample(key: jax.Array, logits: jax.Array, allowed: jax.Array) -> jax.Array:
    """Sample an action from ``softmax(logits)`` restricted to the ``allowed`` ones; int32."""
    return jax.random.categorical(key, masked_logits(logits, allowed)).astype(jnp.int32)


def masked_argmax(logits: jax.Array, allowed: jax.Array) -> jax.Array:
    """The allowed action with the largest logit; int32 scalar."""
    return jnp.argmax(masked_logits(logits, allowed)).astype(jnp.int32)


def decode(key: jax.Array, logits: jax.Array, allowed: jax.Array, greedy) -> jax.Array:
    """The allowed action with the largest logit where ``greedy`` (a traced bool) holds, else a
    draw from the softmax over the allowed actions; int32 scalar. The draw uses ``key`` either
    way, so a greedy and a sampling episode of one call see the same random numbers."""
    best = masked_argmax(logits, allowed)
    return jnp.where(greedy, best, masked_sample(key, logits, allowed)).astype(jnp.int32)


def no_memory(weights, state: State, key: jax.Array, context) -> tuple:
    """``init_fn`` of a memoryless policy: the empty carry."""
    del weights, state, key, context
    return ()


def carry_context(weights, state: State, key: jax.Array, context):
    """``init_fn`` of an agent whose carry is its episode's context (θ, a decoding flag)."""
    del weights, state, key
    return context


def _uniform_act(weights, carry, state: State, key: jax.Array):
    del weights
    return masked_sample(key, jnp.zeros((NUM_ACTIONS,)), state.allowed), carry


def random_policy() -> Policy:
    """Uniform over the allowed actions."""
    return Policy("random", no_memory, _uniform_act, decoding="sample")


@dataclasses.dataclass(frozen=True)
class _MembersInit:
    """``init_fn`` of a :class:`SharedProgram`: every member's carry, a tuple."""

    members: tuple

    def __call__(self, weights, state: State, key: jax.Array, context):
        _, parts = weights
        context = (None,) * len(self.members) if context is None else context
        return tuple(f(p, state, key, c) for f, p, c in zip(self.members, parts, context))

    @property
    def batched(self):
        """Each member's init over a batch, its own way (:func:`vmap_init`); None (vmapped
        whole) when no member batches itself."""
        if all(getattr(f, "batched", None) is None for f in self.members):
            return None

        def batched(weights, states: State, keys: jax.Array, contexts):
            _, parts = weights
            contexts = (None,) * len(self.members) if contexts is None else contexts
            members = zip(self.members, parts, contexts)
            return tuple(vmap_init(f)(p, states, keys, c) for f, p, c in members)

        return batched


@dataclasses.dataclass(frozen=True)
class _MembersAct:
    """``act_fn`` of a :class:`SharedProgram`: the member ``weights[0]`` acts (``lax.switch``:
    the index is the same for every episode of a call, so only that member's act runs).

    Over a batch (``batched``, what the rollouts call through :func:`vmap_act`) the switch is
    outside the vectorised acts, and each member's act runs over the episodes as its own policy
    would (in its ``act_block``)."""

    members: tuple
    blocks: tuple

    def _switch(self, weights, carry, act_of):
        index, parts = weights

        def branch(i):
            def run(carry):
                action, own = act_of(i)(parts[i], carry[i])
                return action.astype(jnp.int32), carry[:i] + (own,) + carry[i + 1 :]

            return run

        return jax.lax.switch(index, [branch(i) for i in range(len(self.members))], carry)

    def __call__(self, weights, carry, state: State, key: jax.Array):
        act_of = lambda i: lambda p, c: self.members[i](p, c, state, key)
        return self._switch(weights, carry, act_of)

    def batched(self, weights, carries, states: State, keys: jax.Array):
        def act_of(i):
            act = vmap_act(self.members[i], self.blocks[i])
            return lambda p, c: act(p, c, states, keys)

        return self._switch(weights, carries, act_of)


def _first_rows(contexts, k: int):
    # On the host: eager ``jnp.repeat`` would compile for every ``k``.
    return jax.tree.map(lambda x: np.repeat(np.asarray(x)[:1], k, 0), contexts)


class SharedProgram:
    """Agents of different families as members of one compiled rollout.

    Every pool program holds the environment's reset and step, most of its compilation; agents
    whose ``act_fn`` differ (the IRL agent, BC) would compile it once each. ``member(policy)``
    returns ``policy`` as a member of the program: it plays exactly as ``policy`` (its own
    ``weights``, ``contexts``, name and decoding, its act over the episodes in its own
    ``act_block``; the others' carried along, unused), and every member shares one ``init_fn``
    and one ``act_fn``, so ``rollout.run_pool`` compiles them once for a given queue and slots.
    Which member acts is data (``weights[0]``, the same for every episode of a call).

    Args:
      templates: one policy of each member family (their functions and ``act_block``; their
        ``weights`` and first context stand in for the absent members of a call).
    """

    def __init__(self, templates: Sequence[Policy]):
        self.templates = tuple(templates)
        self.init_fn = _MembersInit(tuple(t.init_fn for t in self.templates))
        self.act_fn = _MembersAct(
            tuple(t.act_fn for t in self.templates), tuple(t.act_block for t in self.templates)
        )

    def _index(self, policy: Policy) -> int | None:
        family = (policy.init_fn, policy.act_fn, policy.act_block)
        return next(
            (
                i
                for i, t in enumerate(self.templates)
                if (t.init_fn, t.act_fn, t.act_block) == family
            ),
            None,
        )

    def join(self, policy: Policy) -> Policy:
        """``policy`` as a member where it is of a member family (``member``), else itself (a
        program of its own: a BC network of another shape, say)."""
        return policy if self._index(policy) is None else self.member(policy)

    def member(self, policy: Policy) -> Policy:
        """``policy`` (of one of the templates' families) as a member of the program."""
        index = self._index(policy)
        if index is None:
            raise InputError(f"SharedProgram: {policy.name!r} is not of a member family")
        k = num_contexts(policy) or 1
        parts = tuple(
            policy.weights if i == index else t.weights for i, t in enumerate(self.templates)
        )
        contexts = tuple(
            policy.contexts if i == index else _first_rows(t.contexts, k)
            for i, t in enumerate(self.templates)
        )
        return policy._replace(
            init_fn=self.init_fn,
            act_fn=self.act_fn,
            weights=(to_device(index, np.int32), parts),
            contexts=contexts,
            act_block=None,  # each member's own, inside the shared act
        )
