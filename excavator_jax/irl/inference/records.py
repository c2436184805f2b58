"""Fit records: the fit JSON, its draws file, the parameters of a record, and trace plots."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from excavator_jax.core import fileio
from excavator_jax.core.errors import InputError
from excavator_jax.core.host import to_device
from excavator_jax.irl.dataset import FeatureDataset
from excavator_jax.irl.inference.diagnostics import _scalar_components
from excavator_jax.irl.inference.fit import FitResult
from excavator_jax.irl.inference.posterior import Theta
from excavator_jax.irl.likelihood import validate_theta
from excavator_jax.irl.modules import Module, default_modules, module_from_dict, module_to_dict

__all__ = [
    "DIAGNOSTICS",
    "DRAWS_FIELDS",
    "TIMING",
    "data_info",
    "draws_path",
    "netcdf_path",
    "fit_draws",
    "fit_to_json",
    "load_draws",
    "theta_from_json",
    "plot_traces",
    "thin_draws",
    "write_fit",
]


def data_info(dataset: FeatureDataset) -> dict[str, int]:
    """``{"episodes": E, "timesteps": number of valid timesteps}`` for :func:`fit_to_json`."""
    valid = np.asarray(dataset.valid)
    return {"episodes": int(valid.shape[0]), "timesteps": int(valid.sum())}


def _tolist(x: Any) -> Any:
    x = np.asarray(x)
    return float(x) if x.ndim == 0 else x.astype(float).tolist()


#: The ``diagnostics`` of a fit record: the first six are integers or floats of the fit; the
#: rest describe the sampler's work.
DIAGNOSTICS = (
    "rhat_max",
    "ess_bulk_min",
    "divergences",
    "chains",
    "warmup",
    "samples",
    "acceptance",
    "steps_per_draw",
    "tree_depth_max",
    "gradients",
    "coordinates",
    "adaptation",
    "design_timesteps",
)

#: The ``timing_s`` of a fit record.
TIMING = ("features", "compile", "warmup", "draws", "sampling", "total")


def _json_value(value: Any) -> Any:
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    return float(value)


def fit_to_json(
    result: FitResult, modules: Sequence[Module], data_info: dict[str, int]
) -> dict[str, Any]:
    """A JSON-ready record of a fit.

    Args:
      result: From :func:`fit_nuts`.
      modules: The modules the fit used (same order as ``r`` and ``gamma``).
      data_info: ``{"episodes", "timesteps"}``, e.g. from :func:`data_info`.

    Returns:
      A dict with exactly the keys ``modules`` (list of module dicts), ``params`` (the point
      estimate: ``{"r": [...], "gamma": [...], "eta": float}``), ``posterior`` (nested per
      parameter: ``{"r": {"mean": [...], "q05": [...], "q95": [...], "rhat": [...],
      "ess_bulk": [...]}, "gamma": {...}}``, plus ``"eta"`` with scalar entries when it was
      sampled), ``diagnostics`` (:data:`DIAGNOSTICS` that the fit has), ``timing_s``
      (:data:`TIMING` that the fit has) and ``data`` (``episodes``, ``timesteps``).
    """
    out = {
        "modules": [module_to_dict(m) for m in modules],
        "params": {k: _tolist(result.theta[k]) for k in ("r", "gamma", "eta")},
        "posterior": {
            name: {stat: _tolist(s[stat]) for stat in ("mean", "q05", "q95", "rhat", "ess_bulk")}
            for name, s in result.summary.items()
        },
        "diagnostics": {
            k: _json_value(result.diagnostics[k])
            for k in DIAGNOSTICS
            if result.diagnostics.get(k) is not None
        },
        "timing_s": {k: float(result.timing[k]) for k in TIMING if k in result.timing},
        "data": {"episodes": int(data_info["episodes"]), "timesteps": int(data_info["timesteps"])},
    }
    json.dumps(out)  # fail here, not in the caller's writer, if anything is not JSON
    return out


def theta_from_json(d: dict[str, Any]) -> tuple[Theta, tuple[Module, ...]]:
    """θ and the modules of a :func:`fit_to_json` record or of a file holding only ``params``.

    Args:
      d: A dict with ``params`` (``{"r", "gamma", "eta"}``) and optionally ``modules``
        (defaults to :func:`excavator_jax.irl.modules.default_modules`).

    Returns:
      ``(theta, modules)`` with θ's leaves as float arrays.

    Raises:
      InputError: When ``params`` is missing, not numbers or outside its domain, or ``modules``
        is not a list of valid module dicts; the message names the entry.
    """
    if not isinstance(d, dict):
        raise InputError(f"expected a JSON object with 'params', got {type(d).__name__}")
    if "params" not in d:
        raise InputError("JSON record has no 'params'")
    if "modules" in d:
        listed = d["modules"]
        if not isinstance(listed, list) or not listed:
            raise InputError(
                f"'modules': expected a non-empty list of module objects, got {listed!r}"
            )
        modules = []
        for i, m in enumerate(listed):
            if not isinstance(m, dict):
                raise InputError(f"'modules'[{i}]: expected a module object, got {m!r}")
            try:
                modules.append(module_from_dict(m))
            except (TypeError, ValueError) as err:
                raise InputError(f"'modules'[{i}]: {err}") from None
        modules = tuple(modules)
    else:
        modules = default_modules()
    raw = d["params"]
    if not isinstance(raw, dict):
        raise InputError(f"'params': expected an object with r, gamma, eta, got {raw!r}")
    theta = {}
    for k in ("r", "gamma", "eta"):
        if k not in raw:
            continue
        try:
            theta[k] = np.asarray(raw[k], np.float64)
        except (TypeError, ValueError, OverflowError):
            raise InputError(f"params['{k}']: expected numbers, got {raw[k]!r}") from None
    validate_theta(theta, len(modules), name="params")  # the file's key
    return {k: to_device(v) for k, v in theta.items()}, modules


def plot_traces(result: FitResult, path: str) -> None:
    """Writes a PNG of post-warmup chain traces, one panel per scalar parameter.

    Like the paper's Figure 2: draw index on the x axis, one colour per chain.

    Args:
      result: From :func:`fit_nuts`.
      path: Output file (PNG).
    """
    # A bare Figure renders with the Agg canvas and leaves pyplot's global state alone.
    from matplotlib.figure import Figure

    comps = _scalar_components(result.samples)
    fig = Figure(figsize=(8, 1.8 * len(comps)))
    axes = fig.subplots(len(comps), 1, sharex=True, squeeze=False)
    for ax, (name, value) in zip(axes[:, 0], comps.items(), strict=True):
        for c in range(value.shape[0]):
            ax.plot(value[c], lw=0.6, color=f"C{c}", label=f"chain {c}")
        ax.set_ylabel(name)
    axes[0, 0].legend(loc="upper right", fontsize="small", ncol=value.shape[0])
    axes[-1, 0].set_xlabel("draw (after warm-up)")
    fig.tight_layout()
    fileio.save_figure(fig, path, dpi=120)


#: Arrays of a draws file and their dimensions (``N``: modules).
DRAWS_FIELDS = {
    "r": ("chains", "draws", "N"),
    "gamma": ("chains", "draws", "N"),
    "eta": ("chains", "draws"),
}


def draws_path(fit_path: str) -> str:
    """``FIT_draws.npz`` beside ``FIT.json``: the fit's draws as plain arrays."""
    root = fit_path[: -len(".json")] if fit_path.endswith(".json") else fit_path
    return root + "_draws.npz"


def netcdf_path(fit_path: str) -> str:
    """``FIT.nc`` beside ``FIT.json``: the fit's draws as an ArviZ ``InferenceData``."""
    root = fit_path[: -len(".json")] if fit_path.endswith(".json") else fit_path
    return root + ".nc"


def fit_draws(result: FitResult) -> dict[str, np.ndarray]:
    """The posterior draws of a fit in constrained space: ``r``, ``gamma`` ``(chains, draws, N)``
    and ``eta`` ``(chains, draws)`` (a fixed ``eta`` repeated, so every draw is a whole θ)."""
    r = np.asarray(result.samples["r"], np.float64)
    eta = result.samples.get("eta")
    if eta is None:
        eta = np.full(r.shape[:2], float(np.asarray(result.theta["eta"])))
    return {
        "r": r,
        "gamma": np.asarray(result.samples["gamma"], np.float64),
        "eta": np.asarray(eta),
    }


def write_fit(path: str, result: FitResult, record: dict[str, Any]) -> str:
    """Write the fit record to ``path``, its draws to ``FIT_draws.npz`` and ``FIT.nc`` beside it.

    ``FIT_draws.npz`` holds :func:`fit_draws` (what ``evaluate --draws`` reads); ``FIT.nc`` is an
    ArviZ ``InferenceData`` (:mod:`~excavator_jax.irl.inference.netcdf`): the constrained and
    unconstrained draws with the sampler's statistics. The record names them under
    ``"draws_file"`` and ``"netcdf_file"`` (relative to the record's folder); the draws are
    written first, so a record on disk always has its draws. Returns the ``.npz`` path.
    """
    from excavator_jax.irl.inference.netcdf import write_netcdf

    fileio.check_writable(path)
    target, netcdf = draws_path(path), netcdf_path(path)
    with fileio.atomic_open(target) as f:
        np.savez(f, **fit_draws(result))
    write_netcdf(netcdf, result, [m["name"] for m in record["modules"]])
    names = {"draws_file": os.path.basename(target), "netcdf_file": os.path.basename(netcdf)}
    fileio.write_json(path, dict(record, **names))
    return target


def load_draws(fit_path: str, record: dict[str, Any], num_modules: int) -> dict[str, np.ndarray]:
    """The draws a fit record names (``"draws_file"``: a ``.nc``, or an older ``.npz``), validated.

    Raises:
      InputError: the record names no draws file, or the file is missing, unreadable, of the
        wrong shapes, or holds a θ outside its domain.
    """
    name = record.get("draws_file") if isinstance(record, dict) else None
    if not isinstance(name, str) or not name:
        raise InputError(f"{fit_path}: the fit names no draws file ('draws_file'); refit it")
    path = os.path.join(os.path.dirname(os.path.abspath(fit_path)), name)
    if name.endswith(".nc"):
        from excavator_jax.irl.inference.netcdf import read_draws

        arrays = read_draws(path)
    else:
        arrays = fileio.read_npz(path, "posterior draws")
    missing = [k for k in DRAWS_FIELDS if k not in arrays]
    if missing:
        raise InputError(f"{path}: missing array(s) {', '.join(missing)}")
    r, gamma, eta = (np.asarray(arrays[k]) for k in DRAWS_FIELDS)
    for key, value in (("r", r), ("gamma", gamma), ("eta", eta)):
        if value.dtype.kind != "f":
            raise InputError(f"{path}: {key}: expected floats, got dtype {value.dtype}")
    if r.ndim != 3 or r.shape[2] != num_modules or gamma.shape != r.shape:
        raise InputError(
            f"{path}: r and gamma must be (chains, draws, {num_modules}), got {r.shape} and "
            f"{gamma.shape}"
        )
    if eta.shape != r.shape[:2]:
        raise InputError(f"{path}: eta must be (chains, draws) = {r.shape[:2]}, got {eta.shape}")
    bad = ~(np.all(np.isfinite(r), -1) & np.all((gamma > 0) & (gamma < 1), -1))
    bad |= ~(np.isfinite(eta) & (eta > 0)) | (np.abs(r.sum(-1) - 1) > 1e-4) | np.any(r < 0, -1)
    if bad.any():
        c, d = (int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{path}: draw {d} of chain {c} is outside the parameters' domain")
    return {"r": r, "gamma": gamma, "eta": eta}


def thin_draws(draws: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """``n`` draws evenly spread over chains and iterations: leaves with a leading axis ``n``.

    The draws are taken chain-major at evenly spaced positions, so every chain contributes about
    ``n / chains`` draws spread over its whole run.

    Raises:
      InputError: ``n`` is not between 1 and the number of draws.
    """
    chains, per_chain = draws["eta"].shape
    total = chains * per_chain
    if int(n) != n or not 1 <= n <= total:
        raise InputError(f"draws: expected a count in 1..{total} (chains x draws), got {n!r}")
    index = np.round(np.linspace(0, total - 1, int(n))).astype(int)
    flat = {k: v.reshape((total,) + v.shape[2:]) for k, v in draws.items()}
    return {k: v[index] for k, v in flat.items()}
