"""A fit's posterior as an ArviZ ``InferenceData`` netCDF file (``FIT.nc``).

The file holds two groups, in ArviZ's layout (``arviz.from_netcdf`` opens it; so does
``xarray.open_dataset(path, group=...)``):

* ``posterior``: the constrained parameters ``r``, ``gamma`` ``(chain, draw, module)`` and ``eta``
  ``(chain, draw)`` (when sampled; a fixed ``eta`` is the group's ``fixed_eta`` attribute), and
  the unconstrained coordinates NUTS ran on (``log_contrast``, ``gamma_logit`` ``(chain, draw,
  module)``, or ``r_logits`` ``(chain, draw, r_logit)``, ``gamma_logit`` and ``log_eta``), with
  the modules' names as the ``module`` coordinate;
* ``sample_stats``: ``diverging``, ``tree_depth``, ``energy``, ``acceptance_rate``,
  ``step_size``, ``n_steps`` (leapfrog steps) and ``lp`` (log-density), all ``(chain, draw)``.

It is written with xarray, ArviZ's data layer, so that writing a fit does not pay ArviZ's own
import (about a second); the tests open it with ArviZ.
"""

from __future__ import annotations

import datetime
import importlib.metadata
from collections.abc import Sequence
from typing import Any

import numpy as np

from excavator_jax.core import fileio
from excavator_jax.core.errors import InputError
from excavator_jax.irl.inference.fit import FitResult

__all__ = ["inference_data_groups", "read_draws", "write_netcdf"]

#: The groups of the file, in the order they are written.
GROUPS = ("posterior", "sample_stats")


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def inference_data_groups(result: FitResult, module_names: Sequence[str]) -> dict[str, Any]:
    """``{"posterior": xarray.Dataset, "sample_stats": xarray.Dataset}`` of a fit.

    Args:
      result: From :func:`excavator_jax.irl.inference.fit_nuts` (with its ``trace``).
      module_names: The ``N`` modules' names, the ``module`` coordinate.
    """
    import xarray as xr

    trace = result.trace
    if trace is None:
        raise InputError("the fit has no trace (its draws were not kept)")
    names = [str(n) for n in module_names]
    chains, draws = trace.is_divergent.shape
    coords = {"chain": np.arange(chains), "draw": np.arange(draws), "module": names}
    if "r_logits" in trace.position:
        coords["r_logit"] = names[:-1]  # the logit of each module against the last
    per_module = ("chain", "draw", "module")
    variables = {
        name: (per_module, np.asarray(result.samples[name], np.float64)) for name in ("r", "gamma")
    }
    attrs = {
        "created_at": datetime.datetime.now(datetime.UTC).isoformat(),
        "inference_library": "blackjax",
        "inference_library_version": _version("blackjax"),
        "creator": "excavator_jax",
        "coordinates": str(result.diagnostics.get("coordinates", "")),
        "adaptation": str(result.diagnostics.get("adaptation", "")),
    }
    if "eta" in result.samples:
        variables["eta"] = (("chain", "draw"), np.asarray(result.samples["eta"], np.float64))
    else:
        attrs["fixed_eta"] = float(np.asarray(result.theta["eta"]))
    for name, value in trace.position.items():
        value = np.asarray(value)
        dims = {"r_logits": "r_logit"}.get(name, "module")
        variables[name] = (("chain", "draw", dims)[: value.ndim], value)
    stats = {
        "diverging": np.asarray(trace.is_divergent, bool),
        "tree_depth": np.asarray(trace.tree_depth, np.int64),
        "energy": np.asarray(trace.energy, np.float64),
        "acceptance_rate": np.asarray(trace.acceptance_rate, np.float64),
        "step_size": np.broadcast_to(np.asarray(trace.step_size)[:, None], (chains, draws)),
        "n_steps": np.asarray(trace.num_integration_steps, np.int64),
        "lp": np.asarray(trace.logdensity, np.float64),
    }
    posterior = xr.Dataset(variables, coords=coords, attrs=attrs)
    sample_stats = xr.Dataset(
        {k: (("chain", "draw"), v) for k, v in stats.items()},
        coords={"chain": coords["chain"], "draw": coords["draw"]},
        attrs=attrs,
    )
    return {"posterior": posterior, "sample_stats": sample_stats}


def write_netcdf(path: str, result: FitResult, module_names: Sequence[str]) -> None:
    """Writes the fit's :func:`inference_data_groups` to ``path`` (netCDF-4), atomically."""
    groups = inference_data_groups(result, module_names)
    with fileio.atomic_path(path) as tmp:
        for i, group in enumerate(GROUPS):
            groups[group].to_netcdf(
                tmp, mode="w" if i == 0 else "a", group=group, engine="h5netcdf"
            )


def read_draws(path: str) -> dict[str, np.ndarray]:
    """``r``, ``gamma`` ``(chains, draws, N)`` and ``eta`` ``(chains, draws)`` of a fit's ``.nc``.

    A fixed ``eta`` is repeated, so that every draw is a whole θ.

    Raises:
      InputError: the file is missing, not netCDF, or has no posterior group with ``r`` and
        ``gamma``.
    """
    import xarray as xr

    try:
        with xr.open_dataset(path, group="posterior", engine="h5netcdf") as posterior:
            missing = [k for k in ("r", "gamma") if k not in posterior]
            if missing:
                raise InputError(f"{path}: the posterior has no {', '.join(missing)}")
            r = np.asarray(posterior["r"].values)
            gamma = np.asarray(posterior["gamma"].values)
            if "eta" in posterior:
                eta = np.asarray(posterior["eta"].values)
            elif "fixed_eta" in posterior.attrs:
                eta = np.full(r.shape[:2], float(posterior.attrs["fixed_eta"]))
            else:
                raise InputError(f"{path}: the posterior has no eta (nor a fixed_eta attribute)")
    except FileNotFoundError:
        raise InputError(f"posterior draws: no such file {path!r}") from None
    except InputError:
        raise
    except Exception as err:  # h5py and xarray errors all mean: not such a file
        raise InputError(
            f"posterior draws: cannot read {path!r} as a fit's netCDF ({type(err).__name__}: {err})"
        ) from None
    return {"r": r, "gamma": gamma, "eta": eta}
