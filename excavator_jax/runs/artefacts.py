"""One reader per kind of file the library writes, up to the agent it makes.

Every command and study that turns a file into an agent reads it here, so that each format has
one reader and every agent acts as its file says:

* a **fit** (``excavator-jax fit``'s ``FIT.json``, or a JSON file holding only ``params`` and
  optionally ``modules``): :func:`load_fit` reads θ (the point estimate, or ``draws=S``
  posterior draws), the reward's modules and the lookahead the features were computed with
  (``data.lookahead``; the default lookahead for a file without one); :func:`irl_agent` is the
  IRL agent of a fit, acting with that lookahead;
* a **BC checkpoint** folder: :func:`bc_agent` (``agents.bc.bc_policy``, its errors naming the
  folder);
* **scenarios** and **demonstrations**: ``sim.scenarios.load_scenarios`` and
  ``runs.demos.load_demos``, the formats' own readers, re-exported here.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, NamedTuple

from excavator_jax.agents import bc
from excavator_jax.agents.modular import irl_policy
from excavator_jax.agents.policy import Policy
from excavator_jax.core import fileio
from excavator_jax.core.errors import InputError
from excavator_jax.irl import inference
from excavator_jax.irl.features import LookaheadConfig, lookahead_from_dict
from excavator_jax.irl.modules import Module
from excavator_jax.runs.demos import load_demos
from excavator_jax.sim.env import Env
from excavator_jax.sim.scenarios import load_scenarios

__all__ = ["Fit", "bc_agent", "fit_from_record", "irl_agent", "load_demos", "load_fit"]
__all__ += ["load_scenarios"]


class Fit(NamedTuple):
    """A fit, read: what the IRL agent of that fit acts with.

    Attributes:
      theta: θ = ``{"r": (N,), "gamma": (N,), "eta": ()}``, the point estimate; or, read with
        ``draws=S``, ``S`` posterior draws (every leaf with a leading axis ``S``).
      modules: the reward's ``N`` modules.
      lookahead: the lookahead of the features the fit saw (the agent acts with it).
      record: the fit JSON as read.
    """

    theta: dict[str, Any]
    modules: tuple[Module, ...]
    lookahead: LookaheadConfig
    record: dict[str, Any]


def fit_from_record(
    record: dict[str, Any], *, path: str | None = None, draws: int | None = None
) -> Fit:
    """A fit from its JSON record (read already).

    Args:
      record: the fit JSON.
      path: the file it was read from (the draws file lies beside it; named in errors).
      draws: ``S``: θ as ``S`` posterior draws, evenly thinned over chains and iterations
        (``inference.thin_draws``), instead of the point estimate.

    Raises:
      InputError: an invalid record, a missing or invalid draws file, or a count out of range.
    """
    where = "fit" if path is None else f"fit {path!r}"
    try:
        theta, modules = inference.theta_from_json(record)
        stored = record.get("data", {}).get("lookahead") if isinstance(record, dict) else None
        lookahead = LookaheadConfig() if stored is None else lookahead_from_dict(stored)
    except (InputError, AttributeError) as err:
        raise InputError(f"{where}: invalid fit file: {err}") from None
    if draws is not None:
        if path is None:
            raise InputError("fit: its posterior draws lie beside its file; give its path")
        theta = inference.thin_draws(inference.load_draws(path, record, len(modules)), draws)
    return Fit(theta=theta, modules=tuple(modules), lookahead=lookahead, record=record)


def load_fit(path: str, *, draws: int | None = None) -> Fit:
    """Read a fit file (see :func:`fit_from_record`).

    Raises:
      InputError: the file is missing, unreadable or invalid, naming it.
    """
    return fit_from_record(fileio.read_json(path, "fit"), path=path, draws=draws)


def irl_agent(
    fit: Fit,
    env: Env,
    *,
    theta: dict[str, Any] | Sequence[dict[str, Any]] | None = None,
    decoding: str | None = None,
    episode_greedy=None,
) -> Policy:
    """The IRL agent of ``fit``: its modules, its lookahead, and its θ (or ``theta``: another θ
    of the same modules, such as a batch of ablations), decoded as ``decoding`` or
    ``episode_greedy`` (``agents.modular.irl_policy``)."""
    return irl_policy(
        env,
        fit.theta if theta is None else theta,
        fit.modules,
        decoding=decoding,
        lookahead_config=fit.lookahead,
        episode_greedy=episode_greedy,
    )


def bc_agent(folder: str, env: Env, *, decoding: str | None = None, episode_greedy=None) -> Policy:
    """The BC agent of a checkpoint folder (``excavator-jax train-bc``'s ``--out``).

    Raises:
      InputError: no such folder, or a checkpoint that is missing, corrupt or of another input.
    """
    if not os.path.isdir(folder):
        raise InputError(f"bc: no such checkpoint folder {folder!r}")
    return bc.bc_policy(folder, decoding=decoding, episode_greedy=episode_greedy, env=env)
