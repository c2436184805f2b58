"""What the demonstrators share: styles as traced per-episode contexts, and the decoding as data.

A demonstrator (the expert planner, the human-like operator) is a *planner* and a family of
*styles*. The planner is a frozen dataclass of its static settings with two methods,

* ``init(style, state, key, greedy) -> carry``: its memory at the start of an episode;
* ``act(style, carry, state, key, greedy) -> (action, carry)``: one decision,

and a style is a pytree of floats (one operator's habits). :func:`styled_policy` turns a planner
and a list of styles into a :class:`~excavator_jax.agents.policy.Policy` whose per-episode
context is ``{"style": ..., "greedy": ...}``: episode ``i`` is demonstrated by style
``i % len(styles)``, and both the style and the decoding flag are traced, so one compiled rollout
serves every list of styles and both decodings.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import numpy as np

from excavator_jax.agents.policy import Policy, greedy_flags
from excavator_jax.core.errors import InputError
from excavator_jax.core.host import to_device
from excavator_jax.sim.env import Env, State

__all__ = ["Demonstrator", "StyledAct", "StyledInit", "styled_policy", "styles_meta"]


class Demonstrator(NamedTuple):
    """A family of demonstrators, as the registry and the demonstration runs see it.

    Attributes:
      name: what the outputs call it (``"expert"``, ``"human"``).
      planner: ``(env, config) -> planner``, the frozen planner of an environment.
      config: the planner's default static settings.
      default_style: the style of the one-style demonstrator (``--policy expert``).
      draw_styles: ``(k, seed) -> list``, ``k`` distinct styles, the same for the same seed.
      act_block: ``Policy.act_block`` of its policies.
    """

    name: str
    planner: Callable[[Env, Any], Any]
    config: Any
    default_style: Any
    draw_styles: Callable[[int, int], list]
    act_block: int | None = None


@dataclasses.dataclass(frozen=True)
class StyledInit:
    """``init_fn`` of a styled demonstrator: ``(weights, state, key, context) -> (context, carry)``,
    the context ``{"style", "greedy"}`` kept beside the planner's own carry."""

    planner: Any

    def __call__(self, weights, state: State, key: jax.Array, context):
        del weights
        return context, self.planner.init(context["style"], state, key, context["greedy"])


@dataclasses.dataclass(frozen=True)
class StyledAct:
    """``act_fn`` of a styled demonstrator: ``(weights, (context, carry), state, key) ->
    (action, (context, carry))``. Frozen, so that demonstrators of the same planner compare equal
    and share one compiled rollout whatever their styles and decodings."""

    planner: Any

    def __call__(self, weights, carry, state: State, key: jax.Array):
        del weights
        context, inner = carry
        action, inner = self.planner.act(context["style"], inner, state, key, context["greedy"])
        return action, (context, inner)


def styled_policy(
    demonstrator: Demonstrator,
    env: Env,
    styles: Sequence[Any] | None = None,
    config: Any = None,
    *,
    decoding: str = "sample",
    episode_greedy=None,
) -> Policy:
    """Several demonstrators at once: episode ``i`` is demonstrated with ``styles[i % K]``.

    Args:
      demonstrator: the family (``expert.EXPERT``, ``human.HUMAN``).
      env: the environment it plans in.
      styles: ``K`` styles (the family's default style alone when None).
      config: the planner's static settings (the family's default when None).
      decoding: ``"sample"`` or ``"greedy"``, for every episode.
      episode_greedy: instead, ``(K,)`` bool, one flag per style.

    Raises:
      InputError: an empty list of styles, or an unknown decoding.
    """
    styles = [demonstrator.default_style] if styles is None else list(styles)
    if not styles:
        raise InputError(f"styles: expected at least one {demonstrator.name} style")
    planner = demonstrator.planner(env, demonstrator.config if config is None else config)
    stacked = jax.tree.map(lambda *xs: to_device(np.stack(xs), np.float32), *styles)
    flags, label = greedy_flags(decoding, len(styles), episode_greedy)
    return Policy(
        demonstrator.name,
        StyledInit(planner),
        StyledAct(planner),
        contexts={"style": stacked, "greedy": flags},
        decoding=label,
        act_block=demonstrator.act_block,
    )


def styles_meta(name: str, styles) -> dict:
    """``meta`` of a demonstration set from a styled demonstrator: how to record it again
    (``"policy": "NAME --styles K"``) and each style's parameters (dataclasses of floats)."""
    return {
        "policy": f"{name} --styles {len(styles)}",
        "styles": [{k: float(v) for k, v in dataclasses.asdict(s).items()} for s in styles],
    }
