"""Demonstration sets: record a policy's episodes, save them, load and validate them.

A demonstration set holds, per episode, the scenario, the states needed to recompute the
lookahead features (joint angles per decision; the rover's and the objects' poses follow from the
scenario and the decision index), the observations (for behaviour cloning), the actions, the
environment's action masks, the episode length and the outcome, plus metadata: who or what
demonstrated, the seed, and the format version. Episodes are padded to ``max_decisions``.

The file format is a ``.npz`` archive (``FORMAT_VERSION``); scenario fields are stored under
``scenario.<field>`` and the metadata as JSON in ``meta_json``.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, NamedTuple

import jax
import numpy as np

from excavator_jax.agents.demonstrator import Demonstrator, styled_policy, styles_meta
from excavator_jax.agents.policy import Policy, num_contexts
from excavator_jax.core import fileio
from excavator_jax.core.errors import InputError
from excavator_jax.runs.pool import SLOTS
from excavator_jax.runs.rollout import run_chunks
from excavator_jax.sim.env import NOOP, NUM_ACTIONS, OBS_SIZE, Env, default_env
from excavator_jax.sim.scenarios import FIELDS, Scenarios, validate_scenarios

FORMAT_VERSION = 1
_SCENARIO_PREFIX = "scenario."


class Demos(NamedTuple):
    """A set of demonstrated episodes (numpy arrays, leading axis ``E``, time axis ``T``).

    Attributes:
      scenarios: ``Scenarios`` of the episodes, ``(E,)``.
      qpos: ``(E, T, 3)`` joint angles before each decision, radians.
      obs: ``(E, T, OBS_SIZE)`` observations before each decision.
      actions: ``(E, T)`` int32 demonstrated actions (``NOOP`` on padding).
      masks: ``(E, T, NUM_ACTIONS)`` bool allowed actions.
      lengths: ``(E,)`` int32 decisions in each episode.
      success, collided: ``(E,)`` bool outcomes.
      path_length: ``(E,)`` float32 metres the bucket travelled.
      styles: ``(E,)`` int32 demonstrator style index (-1: none).
      meta: dict with ``demonstrator``, ``seed``, ``format_version`` and anything else.
    """

    scenarios: Scenarios
    qpos: np.ndarray
    obs: np.ndarray
    actions: np.ndarray
    masks: np.ndarray
    lengths: np.ndarray
    success: np.ndarray
    collided: np.ndarray
    path_length: np.ndarray
    styles: np.ndarray
    meta: dict

    @property
    def valid(self) -> np.ndarray:
        """``(E, T)`` bool: True on recorded (non-padding) timesteps."""
        return np.arange(self.actions.shape[1])[None, :] < self.lengths[:, None]

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def collect_demos(
    policy: Policy,
    scenarios: Scenarios,
    seed: int,
    *,
    env: Env | None = None,
    chunk_size: int = 64,
    styles: np.ndarray | None = None,
    meta: dict | None = None,
    progress: bool = True,
    mask: str | None = None,
    slots: int = SLOTS,
    queue: int | None = None,
) -> Demos:
    """Roll ``policy`` out on every scenario (vmapped) and record the episodes.

    Args:
      policy: any ``Policy``.
      scenarios: the episodes' layouts, ``(E,)``.
      seed: seed of the episodes' keys; the same seed gives the same demos.
      env: the environment (the default one if None).
      chunk_size: episodes per jitted call (``rollout.ChunkRunner``).
      styles: optional ``(E,)`` style index per episode, stored in the demos (by default, for a
        policy with ``contexts``, episode ``i``'s context index ``i % K``).
      meta: extra metadata (``demonstrator`` defaults to the policy's name).
      progress: show a progress bar over chunks.
      mask: the action-mask variant (``env.MASKS``); the environment's ``EnvConfig.mask``
        (``"oracle"`` by default: a demonstrator is competent) when None.
      slots, queue: the episode pool's slots, and its queue size instead of ``chunk_size``
        (``rollout.ChunkRunner``). The demonstrations' decisions do not depend on them (their
        recorded floats may differ in the last bit).
    """
    env = env or default_env()
    scenarios = validate_scenarios(scenarios)
    count = num_contexts(policy)
    if styles is None and count is not None:
        styles = np.arange(len(scenarios)) % count
    parts = []
    for _, _, final, traj in run_chunks(
        env,
        policy,
        scenarios,
        seed,
        chunk_size,
        progress,
        "demos",
        masks=mask,
        slots=slots,
        queue=queue,
    ):
        parts.append(jax.tree.map(np.asarray, (final, traj)))
    finals = [p[0] for p in parts]
    trajs = [p[1] for p in parts]
    cat = lambda xs: np.concatenate(xs, axis=0)
    lengths = cat([f.t for f in finals]).astype(np.int32)
    actions = cat([t.action for t in trajs]).astype(np.int32)
    valid = np.arange(actions.shape[1])[None, :] < lengths[:, None]
    info = {
        "demonstrator": policy.name,
        "seed": int(seed),
        "decoding": policy.decoding,
        "mask": env.config.mask if mask is None else mask,
        "dynamics": env.config.dynamics,
        "format_version": FORMAT_VERSION,
    }
    info.update(meta or {})
    return Demos(
        scenarios=scenarios,
        qpos=cat([t.qpos for t in trajs]).astype(np.float32),
        obs=cat([t.obs for t in trajs]).astype(np.float32),
        actions=np.where(valid, actions, NOOP).astype(np.int32),
        masks=cat([t.allowed for t in trajs]).astype(bool),
        lengths=lengths,
        success=cat([f.success for f in finals]).astype(bool),
        collided=cat([f.collided for f in finals]).astype(bool),
        path_length=cat([f.path_length for f in finals]).astype(np.float32),
        styles=(np.full(len(lengths), -1) if styles is None else np.asarray(styles)).astype(
            np.int32
        ),
        meta=info,
    )


def collect_styled_demos(
    demonstrator: Demonstrator,
    env: Env,
    scenarios: Scenarios,
    seed: int,
    *,
    styles: int = 3,
    config: Any = None,
    decoding: str = "sample",
    episode_greedy=None,
    join=None,
    **collect: Any,
) -> Demos:
    """Demonstrations from ``styles`` distinct demonstrators of one family across the scenarios.

    Episode ``i`` is demonstrated by style ``i % styles``, drawn by the family's
    ``draw_styles(styles, seed)``; the demos' ``styles`` field and metadata (``meta["styles"]``:
    the style parameters) say which style made each episode.

    Args:
      demonstrator: the family (``expert.EXPERT``, ``human.HUMAN``).
      env, scenarios, seed: as :func:`collect_demos`.
      styles: ``K``, the number of styles.
      config: the planner's static settings (the family's default when None).
      decoding, episode_greedy: as ``demonstrator.styled_policy``.
      join: when given, takes the policy before it runs (``policy.SharedProgram.member``: the
        demonstrations run on that program).
      **collect: passed to :func:`collect_demos` (``chunk_size``, ``progress``, ``mask``,
        ``slots``, ``queue``).
    """
    chosen = demonstrator.draw_styles(styles, seed)
    policy = styled_policy(
        demonstrator, env, chosen, config, decoding=decoding, episode_greedy=episode_greedy
    )
    policy = policy if join is None else join(policy)
    meta = styles_meta(demonstrator.name, chosen)
    return collect_demos(policy, scenarios, seed, env=env, meta=meta, **collect)


_ARRAYS = (
    "qpos",
    "obs",
    "actions",
    "masks",
    "lengths",
    "success",
    "collided",
    "path_length",
    "styles",
)


def save_demos(path: str, demos: Demos) -> None:
    """Write ``demos`` to ``path`` (``.npz``) atomically."""
    validate_demos(demos)
    arrays: dict[str, Any] = {name: getattr(demos, name) for name in _ARRAYS}
    for field, value in dataclasses.asdict(demos.scenarios).items():
        arrays[_SCENARIO_PREFIX + field] = np.asarray(value)
    meta = dict(demos.meta, format_version=FORMAT_VERSION)
    arrays["meta_json"] = np.asarray(json.dumps(meta, sort_keys=True))
    with fileio.atomic_open(path) as f:
        np.savez(f, **arrays)


def select_demos(demos: Demos, episodes) -> Demos:
    """The episodes ``episodes`` (indices or a boolean mask) of a demonstration set."""
    index = np.arange(len(demos))[np.asarray(episodes)]
    fields = {name: np.asarray(getattr(demos, name))[index] for name in _ARRAYS}
    return Demos(scenarios=demos.scenarios[index], meta=dict(demos.meta), **fields)


def concat_demos(*sets: Demos) -> Demos:
    """Join demonstration sets episode-wise (the first set's metadata is kept)."""
    scen = jax.tree.map(lambda *xs: np.concatenate(xs), *[d.scenarios for d in sets])
    fields = {name: np.concatenate([getattr(d, name) for d in sets]) for name in _ARRAYS}
    return Demos(scenarios=scen, meta=dict(sets[0].meta), **fields)


# numpy dtype kinds: "f" floats, "iu" integers (``np.integer`` would also admit timedelta64).
_KIND_NAMES = {"f": "floats", "iu": "integers", "b": "dtype bool"}


def _fail(where: str, message: str):
    raise InputError(f"{where}: {message}")


def validate_demos(demos: Demos, where: str = "demos") -> Demos:
    """Check shapes, dtypes, finiteness, action range and masks; return ``demos``.

    Raises:
      InputError: naming the field, episode and timestep that are wrong.
    """
    validate_scenarios(demos.scenarios, f"{where}.scenarios")
    e = len(demos.scenarios)
    actions = np.asarray(demos.actions)
    if actions.ndim != 2 or actions.shape[0] != e:
        _fail(where, f"actions: expected shape ({e}, T), got {actions.shape}")
    if actions.dtype.kind not in "iu":
        _fail(where, f"actions: expected integers, got dtype {actions.dtype}")
    t = actions.shape[1]
    expected = {
        "qpos": ((e, t, 3), "f"),
        "obs": ((e, t, OBS_SIZE), "f"),
        "masks": ((e, t, NUM_ACTIONS), "b"),
        "lengths": ((e,), "iu"),
        "success": ((e,), "b"),
        "collided": ((e,), "b"),
        "path_length": ((e,), "f"),
        "styles": ((e,), "iu"),
    }
    for name, (shape, kind) in expected.items():
        value = np.asarray(getattr(demos, name))
        if value.shape != shape:
            _fail(where, f"{name}: expected shape {shape}, got {value.shape}")
        if value.dtype.kind not in kind:
            _fail(where, f"{name}: expected {_KIND_NAMES[kind]}, got dtype {value.dtype}")
    lengths = np.asarray(demos.lengths)
    if np.any((lengths < 1) | (lengths > t)):
        ep = int(np.argmax((lengths < 1) | (lengths > t)))
        _fail(where, f"lengths: episode {ep} has length {lengths[ep]}, expected 1..{t}")
    path_length = np.asarray(demos.path_length)
    bad = ~np.isfinite(path_length) | (path_length < 0)
    if bad.any():
        ep = int(np.argmax(bad))
        _fail(where, f"path_length: {path_length[ep]} at episode {ep}, expected finite metres >= 0")
    valid = np.arange(t)[None, :] < lengths[:, None]
    for name in ("qpos", "obs"):
        value = np.asarray(getattr(demos, name))
        bad = valid & ~np.all(np.isfinite(value), axis=-1)
        if bad.any():
            ep, ts = np.argwhere(bad)[0]
            _fail(where, f"{name}: NaN or inf at episode {ep}, timestep {ts}")
    bad = valid & ((actions < 0) | (actions >= NUM_ACTIONS))
    if bad.any():
        ep, ts = np.argwhere(bad)[0]
        _fail(
            where,
            f"actions: {actions[ep, ts]} at episode {ep}, timestep {ts} outside "
            f"0..{NUM_ACTIONS - 1}",
        )
    masks = np.asarray(demos.masks)
    allowed = np.take_along_axis(masks, np.clip(actions, 0, NUM_ACTIONS - 1)[..., None], -1)[..., 0]
    bad = valid & ~allowed
    if bad.any():
        ep, ts = np.argwhere(bad)[0]
        _fail(
            where,
            f"actions: {actions[ep, ts]} at episode {ep}, timestep {ts} was not allowed by its mask",
        )
    if not isinstance(demos.meta, dict):
        _fail(where, "meta: expected a dict")
    return demos


def load_demos(path: str) -> Demos:
    """Read and validate a demonstration file written by ``save_demos``.

    Raises:
      InputError: the file is missing or unreadable, has another format version, lacks a key, or
        any field is invalid (the message names the episode and timestep).
    """
    arrays = fileio.read_npz(path, "demos")
    where = f"demos {path!r}"
    if "meta_json" not in arrays:
        _fail(where, "missing key meta_json (not a demonstration file?)")
    try:
        meta = json.loads(str(arrays.pop("meta_json")))
    except json.JSONDecodeError as err:
        _fail(where, f"meta_json is not valid JSON ({err})")
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if version != FORMAT_VERSION or isinstance(version, bool):
        _fail(where, f"format_version {version!r}, expected {FORMAT_VERSION}")
    missing = [k for k in _ARRAYS if k not in arrays]
    missing += [_SCENARIO_PREFIX + f for f in FIELDS if _SCENARIO_PREFIX + f not in arrays]
    if missing:
        _fail(where, f"missing key(s) {', '.join(missing)}")
    scen = {f: arrays[_SCENARIO_PREFIX + f] for f in FIELDS}
    scenarios = validate_scenarios(scen, f"{where}.scenarios")
    demos = Demos(scenarios=scenarios, meta=meta, **{k: arrays[k] for k in _ARRAYS})
    return validate_demos(demos, where)


__all__ = [
    "FORMAT_VERSION",
    "Demos",
    "collect_demos",
    "collect_styled_demos",
    "concat_demos",
    "load_demos",
    "save_demos",
    "select_demos",
    "validate_demos",
]
