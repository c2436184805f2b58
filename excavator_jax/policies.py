"""The spec registry: every agent the library has, by the name the command line uses.

``policy_from_spec("irl:FIT.json", env)`` builds an agent from a spec string, and
``collect_styled_demos("human", ...)`` records a demonstrator with several styles. This module sits
at the top of the package: it imports the agents (``irl``, ``expert``, ``human``, ``bc``) and
nothing imports it, so the agents themselves only know the policy interface
(``excavator_jax.policy``).

The interface's names (``Policy``, ``random_policy``, ``masked_sample``, ...) and ``irl_policy``
stay importable from here, where they used to live.
"""

from __future__ import annotations

import os

from excavator_jax import bc, expert, fileio, human
from excavator_jax.env import Env
from excavator_jax.errors import InputError
from excavator_jax.features import lookahead_from_dict
from excavator_jax.inference import params_from_json
from excavator_jax.irl import action_values, irl_policy
from excavator_jax.names import SPEC_HELP
from excavator_jax.policy import (
    DECODINGS,
    Policy,
    check_decoding,
    masked_argmax,
    masked_sample,
    random_policy,
)

__all__ = [
    "DECODINGS",
    "SPEC_HELP",
    "STYLED",
    "Policy",
    "collect_styled_demos",
    "default_decoding",
    "irl_policy",
    "masked_argmax",
    "masked_sample",
    "module_q_values",
    "policy_from_spec",
    "random_policy",
]

#: ``Q`` of one state's lookahead features (the name this had before ``irl.action_values``).
module_q_values = action_values

#: The demonstrators with styles (``demos --policy NAME --styles K``): each name's collector.
STYLED = {"expert": expert.collect_expert_demos, "human": human.collect_human_demos}

#: Each agent's own decoding when none is asked for: IRL samples from ``softmax(Q / eta)`` (the
#: paper's agent), BC takes the argmax of its logits (the usual way to deploy behaviour cloning),
#: the expert draws from its Boltzmann choice, the human-like operator pauses and misjudges the
#: rover at random (``human``'s docstring), random draws uniformly.
_DEFAULT_DECODING = {
    "random": "sample",
    "expert": "sample",
    "human": "sample",
    "irl": "sample",
    "bc": "greedy",
}


def default_decoding(spec: str) -> str:
    """The decoding the agent of ``spec`` uses when none is asked for."""
    return _DEFAULT_DECODING.get(spec.partition(":")[0], "sample")


def policy_from_spec(
    spec: str, env: Env, *, greedy: bool = False, decoding: str | None = None
) -> Policy:
    """Build a policy from a spec string: ``random``, ``expert``, ``human``, ``irl:FIT.json`` or
    ``bc:DIR``.

    An ``irl:`` file may be a whole fit (``excavator-jax fit`` output) or hold only ``params``
    (and optionally ``modules``), so that known θ can generate demonstrations; the agent acts
    with the fit's lookahead settings (``data.lookahead``) when the file has them.

    Args:
      spec: the spec.
      env: the environment the agent acts in.
      greedy: shorthand for ``decoding="greedy"``.
      decoding: ``"greedy"`` or ``"sample"``; the agent's own default when None (see
        :func:`default_decoding`).

    Raises:
      InputError: an unknown spec or decoding, or a file that is missing or invalid.
    """
    if not isinstance(spec, str) or not spec:
        raise InputError(f"policy: expected a spec ({SPEC_HELP}), got {spec!r}")
    kind, sep, arg = spec.partition(":")
    if decoding is None:
        decoding = "greedy" if greedy else default_decoding(spec)
    decoding = check_decoding(decoding)
    if kind == "random" and not sep:
        if decoding != "sample":
            raise InputError("policy random: draws uniformly; it has no greedy decoding")
        return random_policy()
    if kind == "expert" and not sep:
        # The default demonstrator as a one-style expert: the same compiled rollout as styled
        # demonstrations.
        return expert.styled_expert_policy(env, [expert.ExpertStyle()], decoding=decoding)
    if kind == "human" and not sep:
        return human.styled_human_policy(env, [human.HumanStyle()], decoding=decoding)
    if kind == "irl" and arg:
        record = fileio.read_json(arg, f"policy {spec!r}")
        try:
            params, modules = params_from_json(record)
        except InputError as err:
            raise InputError(f"policy {spec!r}: invalid fit file: {err}") from None
        try:
            stored = record.get("data", {}).get("lookahead") if isinstance(record, dict) else None
            lookahead = None if stored is None else lookahead_from_dict(stored)
        except (InputError, AttributeError) as err:
            raise InputError(f"policy {spec!r}: invalid fit file: {err}") from None
        return irl_policy(env, params, modules, decoding=decoding, lookahead_config=lookahead)
    if kind == "bc" and arg:
        if not os.path.isdir(arg):
            raise InputError(f"policy {spec!r}: no such checkpoint folder {arg!r}")
        try:
            return bc.bc_policy(arg, decoding=decoding, env=env)
        except InputError as err:
            raise InputError(f"policy {spec!r}: {err}") from None
    raise InputError(f"policy: unknown spec {spec!r}; expected {SPEC_HELP}")


def collect_styled_demos(
    spec: str,
    env: Env,
    scenarios,
    seed: int,
    styles: int,
    *,
    decoding: str | None = None,
    mask: str | None = None,
    **kwargs,
):
    """Demonstrations of ``spec`` (a name of :data:`STYLED`) from ``styles`` distinct styles.

    Episode ``i`` is demonstrated by style ``i % styles``, drawn by the demonstrator's own
    ``*_styles(styles, seed)``; ``kwargs`` go to its collector (``chunk_size``, ``progress``).

    Raises:
      InputError: a spec without styles, or an unknown decoding.
    """
    if spec not in STYLED:
        raise InputError(
            f"--styles: only the {' and '.join(STYLED)} policies have styles, got --policy {spec}"
        )
    decoding = check_decoding(decoding or default_decoding(spec))
    return STYLED[spec](env, scenarios, seed, styles=styles, decoding=decoding, mask=mask, **kwargs)
