"""BC checkpoints: ``config.json`` (hyperparameters, input size) and ``params.npz``."""

from __future__ import annotations

import dataclasses
import json
import os

import jax.numpy as jnp
import numpy as np
from flax import nnx

from excavator_jax.agents.bc.model import MLP
from excavator_jax.agents.bc.train import BCConfig
from excavator_jax.core import fileio
from excavator_jax.core.errors import InputError

__all__ = ["INPUTS", "bc_inputs", "load_bc", "save_bc"]

#: Checkpoint format version written to ``config.json``.
_CHECKPOINT_VERSION: int = 1

#: What a BC network reads: the observation (the paper's BC), or the IRL agent's lookahead
#: features of every action (``bc_features``: the lookahead without a learned reward).
INPUTS: tuple[str, ...] = ("obs", "lookahead")


def _flat_arrays(model: MLP) -> dict[str, np.ndarray]:
    return {
        "/".join(map(str, path)): np.asarray(var[...])
        for path, var in nnx.to_flat_state(nnx.state(model))
    }


def save_bc(
    model: MLP, config: BCConfig, directory: str | os.PathLike, inputs: str = "obs"
) -> None:
    """Write ``config.json`` (hyperparameters, input kind and size) and ``params.npz`` (every
    variable, parameters and input statistics) into ``directory``, each atomically.

    Args:
      model: A trained ``MLP``.
      config: The configuration it was trained with (``width`` and ``depth`` must match).
      directory: Created if missing.
      inputs: what the network reads, one of :data:`INPUTS`.
    """
    if inputs not in INPUTS:
        raise InputError(f"inputs: expected one of {', '.join(INPUTS)}, got {inputs!r}")
    directory = os.fspath(directory)
    os.makedirs(directory, exist_ok=True)
    in_features = int(model.obs_mean[...].shape[-1])
    if len(model.hidden) != config.depth or model.head.in_features != config.width:
        raise InputError("config: width/depth do not match the model")
    meta = {
        "version": _CHECKPOINT_VERSION,
        "in_features": in_features,
        "num_actions": int(model.head.out_features),
        "inputs": inputs,
        "config": dataclasses.asdict(config),
    }
    arrays = _flat_arrays(model)
    with fileio.atomic_open(os.path.join(directory, "params.npz"), "wb") as f:
        np.savez(f, **arrays)
    with fileio.atomic_open(os.path.join(directory, "config.json"), "w") as f:
        json.dump(meta, f, indent=2, sort_keys=True)


def _read_config(where: str) -> tuple[dict, BCConfig]:
    """``config.json`` at ``where``: its fields (the sizes checked) and its ``BCConfig``."""
    meta = fileio.read_json(where, "BC checkpoint")
    if not isinstance(meta, dict):
        raise InputError(f"{where}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("version") != _CHECKPOINT_VERSION:
        raise InputError(
            f"{where}: unsupported checkpoint version {meta.get('version')!r}, "
            f"expected {_CHECKPOINT_VERSION}"
        )
    missing = [k for k in ("in_features", "num_actions", "config") if k not in meta]
    if missing:
        raise InputError(f"{where}: missing key(s) {', '.join(missing)}")
    for key in ("in_features", "num_actions"):
        value = meta[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{where}: {key}: expected a positive integer, got {value!r}")
    fields = meta["config"]
    if not isinstance(fields, dict):
        raise InputError(f"{where}: config: expected an object, got {fields!r}")
    known = {f.name for f in dataclasses.fields(BCConfig)}
    for key, value in fields.items():
        if key not in known:
            raise InputError(f"{where}: config: unknown field {key!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: config: {key}: expected a number, got {value!r}")
    try:
        return meta, BCConfig(**fields)
    except (TypeError, ValueError) as err:
        raise InputError(f"{where}: config: {err}") from None


def _read_variables(where: str, arrays: dict, flat) -> nnx.State:
    """The model's state from ``arrays`` (read from ``where``), each variable of ``flat`` (the
    abstract model's flat state) checked: present, of its shape, finite floats."""
    expected = {"/".join(map(str, p)) for p, _ in flat}
    if expected != set(arrays):
        raise InputError(
            f"{where}: variables {sorted(set(arrays) ^ expected)} missing or unexpected"
        )
    leaves = []
    for path, var in flat:
        name = "/".join(map(str, path))
        value = arrays[name]
        if value.shape != var.shape:
            raise InputError(f"{where}: {name} has shape {value.shape}, expected {var.shape}")
        if not np.issubdtype(value.dtype, np.floating):
            raise InputError(f"{where}: {name} has dtype {value.dtype}, expected floats")
        if not np.all(np.isfinite(value)):
            raise InputError(f"{where}: {name} holds NaN or inf")
        leaves.append(var.replace(jnp.asarray(value, var.dtype)))
    return nnx.from_flat_state([(p, v) for (p, _), v in zip(flat, leaves)])


def load_bc(directory: str | os.PathLike) -> tuple[MLP, BCConfig]:
    """Read a checkpoint written by ``save_bc``.

    Returns:
      ``(model, config)``; the model gives identical logits to the one saved.

    Raises:
      InputError: A file is missing or unreadable, has another version, or holds a field or a
        variable of the wrong type, shape or value (NaN, inf); the message names the file.
    """
    directory = os.fspath(directory)
    where = os.path.join(directory, "config.json")
    meta, config = _read_config(where)
    arrays_path = os.path.join(directory, "params.npz")
    arrays = fileio.read_npz(arrays_path, "BC checkpoint")
    # Sizes come from config.json; check them against the arrays before building anything.
    layers = sum(1 for k in arrays if k.startswith("hidden/") and k.endswith("/kernel"))
    if config.depth != layers:
        raise InputError(
            f"{where}: config: depth {config.depth}, but {arrays_path} holds {layers} hidden layers"
        )
    try:
        abstract = nnx.eval_shape(
            lambda: MLP(
                meta["in_features"],
                width=config.width,
                depth=config.depth,
                rngs=nnx.Rngs(0),
                num_actions=meta["num_actions"],
            )
        )
    except (TypeError, ValueError, OverflowError) as err:  # sizes no array can have
        raise InputError(f"{where}: sizes that give no model ({err})") from None
    graphdef, state = nnx.split(abstract)
    state = _read_variables(arrays_path, arrays, nnx.to_flat_state(state))
    return nnx.merge(graphdef, state), config


def bc_inputs(directory: str | os.PathLike) -> str:
    """What the checkpoint's network reads (:data:`INPUTS`; ``"obs"`` for checkpoints that
    predate the field)."""
    where = os.path.join(os.fspath(directory), "config.json")
    meta = fileio.read_json(where, "BC checkpoint")
    inputs = meta.get("inputs", "obs") if isinstance(meta, dict) else "obs"
    if inputs not in INPUTS:
        raise InputError(f"{where}: inputs: expected one of {', '.join(INPUTS)}, got {inputs!r}")
    return inputs
