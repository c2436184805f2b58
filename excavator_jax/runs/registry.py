"""The spec registry: every agent the library has, by the name the command line uses.

``policy_from_spec("irl:FIT.json", env)`` builds an agent from a spec string, and
``styled_demos_from_spec("human", ...)`` records a demonstrator with several styles. This module
sits at the top of ``runs``: it knows every agent family (``modular``, ``expert``, ``human``,
``bc``), and only the studies and the applications import it, so the agents themselves only know
the policy interface (``excavator_jax.agents.policy``).
"""

from __future__ import annotations

from excavator_jax.agents import expert, human
from excavator_jax.agents.demonstrator import styled_policy
from excavator_jax.agents.policy import Policy, check_decoding, random_policy
from excavator_jax.core.errors import InputError
from excavator_jax.core.names import SPEC_HELP
from excavator_jax.runs import artefacts
from excavator_jax.runs.demos import collect_styled_demos
from excavator_jax.sim.env import Env

__all__ = [
    "DEMONSTRATORS",
    "default_decoding",
    "policy_from_spec",
    "styled_demos_from_spec",
]

#: The demonstrators with styles (``demos --policy NAME --styles K``), by name.
DEMONSTRATORS = {d.name: d for d in (expert.EXPERT, human.HUMAN)}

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
    if kind in DEMONSTRATORS and not sep:
        # The default demonstrator as one style: the same compiled rollout as styled
        # demonstrations.
        return styled_policy(DEMONSTRATORS[kind], env, decoding=decoding)
    if kind == "irl" and arg:
        try:
            return artefacts.irl_agent(artefacts.load_fit(arg), env, decoding=decoding)
        except InputError as err:
            raise InputError(f"policy {spec!r}: {err}") from None
    if kind == "bc" and arg:
        try:
            return artefacts.bc_agent(arg, env, decoding=decoding)
        except InputError as err:
            raise InputError(f"policy {spec!r}: {err}") from None
    raise InputError(f"policy: unknown spec {spec!r}; expected {SPEC_HELP}")


def styled_demos_from_spec(
    spec: str,
    env: Env,
    scenarios,
    seed: int,
    styles: int,
    *,
    decoding: str | None = None,
    **collect,
):
    """Demonstrations of ``spec`` (a name of :data:`DEMONSTRATORS`) from ``styles`` distinct
    styles: ``runs.demos.collect_styled_demos`` of that family, ``collect`` passed on
    (``mask``, ``chunk_size``, ``progress``, ...).

    Raises:
      InputError: a spec without styles, or an unknown decoding.
    """
    if spec not in DEMONSTRATORS:
        raise InputError(
            f"--styles: only the {' and '.join(DEMONSTRATORS)} policies have styles, "
            f"got --policy {spec}"
        )
    decoding = check_decoding(decoding or default_decoding(spec))
    return collect_styled_demos(
        DEMONSTRATORS[spec], env, scenarios, seed, styles=styles, decoding=decoding, **collect
    )
