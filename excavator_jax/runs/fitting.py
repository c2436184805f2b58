"""Demonstrations to a fit in one call: features, then NUTS, timed as the fit JSON reports it.

``likelihood`` and ``inference`` take features, never demonstrations, so that they do not depend
on the simulator; this module, one floor up, is the convenience that starts from a
demonstration set. The command line's ``fit``, ``reproduce`` and ``study`` use it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from excavator_jax.irl import inference
from excavator_jax.irl.features import LookaheadConfig, features_of_demos, lookahead_to_dict
from excavator_jax.irl.likelihood import make_log_likelihood
from excavator_jax.irl.modules import Module, default_modules
from excavator_jax.irl.path import PathConfig, off_field
from excavator_jax.runs.demos import Demos
from excavator_jax.sim.env import Env, default_env

__all__ = ["fit_demos", "log_likelihood_of_demos", "path_summary"]


def fit_demos(
    demos: Demos,
    modules: Sequence[Module] | None = None,
    *,
    env: Env | None = None,
    lookahead: LookaheadConfig | None = None,
    dataset=None,
    **nuts_kwargs: Any,
) -> tuple[inference.FitResult, dict[str, Any]]:
    """Features of a demonstration set, then the NUTS fit.

    Args:
      demos: a demonstration set.
      modules: the reward's modules (the paper's two if None).
      env: the environment (the default one if None).
      lookahead: the features' lookahead settings (``LookaheadConfig()`` if None: the IRL agent's
        own, closed-form kinematics, the same distances as ``mjx.kinematics`` to about 1e-5 and
        half its compilation). The fit JSON records them in ``data.lookahead``, and an agent
        built from the file (``irl:FIT.json``) acts with them.
      dataset: the demonstrations' features under ``lookahead``, when already computed
        (several module sets fitted to one demonstration set share one feature pass).
      **nuts_kwargs: passed to ``inference.fit_nuts`` (chains, warmup, samples, seed, ...).

    Returns:
      ``(FitResult, record)`` where ``record`` is the fit JSON (``inference.fit_to_json``) with
      ``timing_s.features`` and ``timing_s.total`` covering the feature computation too, and
      ``data.path`` (:func:`path_summary`) when a module reads the path distance.
    """
    modules = tuple(default_modules() if modules is None else modules)
    lookahead = LookaheadConfig() if lookahead is None else lookahead
    path = PathConfig() if any(m.distance == "path" for m in modules) else None
    start = time.perf_counter()
    if dataset is None:
        dataset = features_of_demos(demos, env, lookahead, path)
    elif path is not None and dataset.path is None:  # a shared feature pass without it
        dataset = dataset._replace(path=features_of_demos(demos, env, lookahead, path).path)
    t_features = time.perf_counter() - start
    result = inference.fit_nuts(dataset, modules, **nuts_kwargs)
    timing = dict(result.timing, features=t_features, total=time.perf_counter() - start)
    result = result._replace(timing=timing)
    record = inference.fit_to_json(result, modules, inference.data_info(dataset))
    record["data"]["lookahead"] = lookahead_to_dict(lookahead)
    record["dynamics"] = (env or default_env()).config.dynamics
    if path is not None:
        record["data"]["path"] = path_summary(dataset, path)
    return result, record


def path_summary(dataset, config: PathConfig) -> dict[str, int]:
    """How many of the features' path distances were read off the field (``irl.path``: a pose
    whose nearest node is not free or cannot reach the dump area), over the allowed actions
    of the valid timesteps, and at the demonstrated actions."""
    valid = np.asarray(dataset.valid)
    allowed = np.asarray(dataset.allowed) & valid[..., None]
    off = off_field(dataset.path, config)
    taken = np.take_along_axis(off, np.asarray(dataset.actions)[..., None], -1)[..., 0]
    return {
        "reads": int(allowed.sum()),
        "off_field": int((off & allowed).sum()),
        "off_field_taken": int((taken & valid).sum()),
    }


def log_likelihood_of_demos(
    demos: Demos, modules: Sequence[Module] | None = None, *, env: Env | None = None
):
    """``f(theta) -> log L`` of a demonstration set (its features computed once)."""
    modules = tuple(default_modules() if modules is None else modules)
    path = PathConfig() if any(m.distance == "path" for m in modules) else None
    return make_log_likelihood(features_of_demos(demos, env, path=path), modules)
