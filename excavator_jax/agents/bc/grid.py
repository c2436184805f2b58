"""The hyperparameter grid search of the paper (dropout x learning rate x width x depth).

Configurations of one network shape share one compiled program (``train._compiled``); the best
is chosen on held-out demonstration episodes.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from typing import Any, Literal, NamedTuple

import jax
import numpy as np
from flax import nnx
from tqdm.auto import tqdm

from excavator_jax.agents.bc.checkpoint import save_bc
from excavator_jax.agents.bc.data import _prepare, _Prepared, _validate
from excavator_jax.agents.bc.model import MLP
from excavator_jax.agents.bc.train import (
    BCConfig,
    _compiled,
    _graphdefs,
    _history,
    _keys,
    _limits,
    _shape_of,
)
from excavator_jax.core.errors import InputError
from excavator_jax.core.host import to_device
from excavator_jax.core.keys import stack_keys

__all__ = [
    "PAPER_GRID",
    "QUICK_GRID",
    "BCGrid",
    "GridResult",
    "grid_search",
    "grid_shapes",
    "train_bc_features_from_demos",
    "train_bc_from_demos",
]


@dataclasses.dataclass(frozen=True)
class BCGrid:
    """A Cartesian hyperparameter grid; every other field comes from the base ``BCConfig``.

    Attributes:
      dropout: Dropout rates to try.
      learning_rate: Adam step sizes to try.
      width: Hidden widths to try.
      depth: Hidden depths to try.
    """

    dropout: tuple[float, ...] = (0.0, 0.1, 0.3)
    learning_rate: tuple[float, ...] = (1e-3, 1e-4, 1e-5)
    width: tuple[int, ...] = (64, 128, 256)
    depth: tuple[int, ...] = (2, 3, 4)

    def configs(self, base: BCConfig) -> list[BCConfig]:
        """All configurations, shape-major (width, depth), then dropout, then learning rate."""
        return [
            dataclasses.replace(base, width=w, depth=d, dropout=p, learning_rate=lr)
            for w, d, p, lr in itertools.product(
                self.width, self.depth, self.dropout, self.learning_rate
            )
        ]

    def __len__(self) -> int:
        return len(self.dropout) * len(self.learning_rate) * len(self.width) * len(self.depth)


#: The paper's grid: dropout {0, 0.1, 0.3} x learning rate {1e-3, 1e-4, 1e-5} x width
#: {64, 128, 256} x depth {2, 3, 4} = 81 configurations.
PAPER_GRID = BCGrid()


QUICK_GRID = BCGrid(dropout=(0.1,), learning_rate=(1e-3, 1e-4), width=(64, 256), depth=(3,))

_GRIDS = {"paper": PAPER_GRID, "quick": QUICK_GRID}


class GridResult(NamedTuple):
    """Outcome of a grid search.

    Attributes:
      best: The selected configuration's fields (``dataclasses.asdict(BCConfig)``) plus its
        ``val_loss``, ``val_accuracy``, ``train_loss`` and ``epochs``.
      table: One dict per configuration, in grid order: ``dropout``, ``learning_rate``,
        ``width``, ``depth``, ``val_loss`` and ``val_accuracy`` (at the restored epoch),
        ``train_loss`` (eval-mode, restored model), ``epochs`` (run) and ``best_epoch``.
      config: The selected ``BCConfig``.
      model: The selected configuration's trained ``MLP`` (restored at its best epoch).
    """

    best: dict[str, Any]
    table: list[dict[str, Any]]
    config: BCConfig
    model: MLP


def _row(config: BCConfig, history: dict[str, Any]) -> dict[str, Any]:
    return {
        "dropout": config.dropout,
        "learning_rate": config.learning_rate,
        "width": config.width,
        "depth": config.depth,
        "val_loss": history["best_val_loss"],
        "val_accuracy": history["best_val_accuracy"],
        "train_loss": history["final_train_loss"],
        "epochs": history["epochs"],
        "best_epoch": history["best_epoch"],
    }


def _train_group(configs: Sequence[BCConfig], prep: _Prepared, in_features: int, vectorized: bool):
    """Train configurations of one network shape; returns ``[(model_state, history), ...]``."""
    shape = _shape_of(configs[0], in_features, prep.n_train)
    init, run = _compiled(shape, vectorized)
    if not vectorized:
        results = []
        for c in configs:
            init_key, train_key = _keys(c)
            ms, os_ = init(init_key, np.float32(c.learning_rate), prep.obs_mean, prep.obs_std)
            out = run(ms, os_, np.float32(c.dropout), train_key, prep.split, *_limits(c))
            results.append((out.best, _history(out)))
        return results
    keys = [_keys(c) for c in configs]
    init_keys = stack_keys([k[0] for k in keys])
    train_keys = stack_keys([k[1] for k in keys])
    lrs = to_device([c.learning_rate for c in configs], np.float32)
    rates = to_device([c.dropout for c in configs], np.float32)
    ms, os_ = init(init_keys, lrs, prep.obs_mean, prep.obs_std)
    out = run(ms, os_, rates, train_keys, prep.split, *_limits(configs[0]))
    return [
        (jax.tree.map(lambda a, i=i: a[i], out.best), _history(out, i)) for i in range(len(configs))
    ]


def grid_search(
    obs,
    actions,
    mask,
    episode_ids,
    grid: BCGrid | Literal["none"] = PAPER_GRID,
    base: BCConfig = BCConfig(),
    *,
    # Loop, not vmap, on a CPU (experiments/bench_bc_grid.py measures both): a vmapped while_loop
    # runs every member until the slowest stops (lr 1e-5 never stops early), and batched matmuls
    # gain nothing on a saturated CPU; vmap only won on the smallest shapes. It is kept for
    # accelerators, where it should win, but that has not been measured.
    vectorized: bool = False,
    progress: bool = True,
) -> GridResult:
    """Train every configuration of ``grid`` and select the best on held-out episodes.

    Every configuration uses the same episode split (from ``base.seed``), so their validation
    losses are comparable. Selection criterion: the lowest validation cross-entropy at each run's
    restored (best) epoch; ties broken by the higher validation accuracy, then by grid order.

    Configurations of one network shape (width, depth) share one compiled program: dropout rate,
    learning rate and seed are array arguments. With ``vectorized=True`` a shape group is trained
    together under ``jax.vmap``; with ``vectorized=False`` (the default) its members run one after
    another.

    Args:
      obs, actions, mask, episode_ids: The demonstrations, as for ``train_bc``.
      grid: A ``BCGrid`` (default: the paper's 81 configurations), or ``"none"`` to train ``base``
        only.
      base: Supplies every field the grid does not vary (batch size, epochs, patience, split,
        seed).
      vectorized: Train each shape group under ``vmap`` (True) or one configuration after another
        (False, faster on CPU; see the comment in the signature).
      progress: Show a tqdm progress bar over shape groups.

    Returns:
      A ``GridResult``.

    Raises:
      InputError: naming the field of the data contract that is violated.
    """
    demos = _validate(obs, actions, mask, episode_ids)
    if isinstance(grid, str):
        if grid != "none":
            raise InputError(f"grid: expected a BCGrid or 'none', got {grid!r}")
        configs = [base]
    else:
        configs = grid.configs(base)
    prep = _prepare(demos, base.val_fraction, base.seed)
    in_features = demos.obs.shape[1]

    groups: dict[tuple[int, int], list[int]] = {}
    for i, c in enumerate(configs):
        groups.setdefault((c.width, c.depth), []).append(i)
    states: list[Any] = [None] * len(configs)
    histories: list[Any] = [None] * len(configs)
    for (_width, _depth), members in tqdm(
        groups.items(), desc="BC grid (shape groups)", disable=not progress
    ):
        results = _train_group([configs[i] for i in members], prep, in_features, vectorized)
        for i, (state, history) in zip(members, results):
            states[i], histories[i] = state, history

    table = [_row(c, h) for c, h in zip(configs, histories)]

    def rank(i):  # a diverged run (NaN loss) ranks last
        loss, acc = table[i]["val_loss"], table[i]["val_accuracy"]
        return (np.nan_to_num(loss, nan=np.inf), -np.nan_to_num(acc, nan=-np.inf))

    best_i = min(range(len(configs)), key=rank)
    best_config = configs[best_i]
    shape = _shape_of(best_config, in_features, prep.n_train)
    model = nnx.merge(_graphdefs(shape)[0], states[best_i])
    best = dataclasses.asdict(best_config) | {
        k: table[best_i][k] for k in ("val_loss", "val_accuracy", "train_loss", "epochs")
    }
    return GridResult(best=best, table=table, config=best_config, model=model)


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.generic | np.ndarray):
        return x.tolist()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def grid_shapes(grid: str, base: BCConfig | None = None) -> list[tuple[int, int]]:
    """The network shapes ``(width, depth)`` that ``train_bc_from_demos(grid=grid, base=base)``
    may choose: the grid's, or ``base``'s alone for ``"none"``."""
    if grid not in (*_GRIDS, "none"):
        raise InputError(f"grid: expected one of paper, quick, none; got {grid!r}")
    if grid == "none":
        base = BCConfig() if base is None else base
        return [(base.width, base.depth)]
    return list(itertools.product(_GRIDS[grid].width, _GRIDS[grid].depth))


def train_bc_from_demos(
    demos,
    directory: str,
    grid: str = "paper",
    seed: int = 0,
    progress: bool = True,
    base: BCConfig | None = None,
) -> dict[str, Any]:
    """Grid-search (``"paper"``, ``"quick"`` or ``"none"``) and train BC on a demonstration set.

    The chosen model is saved to ``directory`` (``load_bc`` / policy spec ``bc:DIR``). ``base``
    supplies what the grid does not vary (``BCConfig(seed=seed)`` by default); with
    ``grid="none"`` it is the one configuration trained.

    Returns:
      ``{"best": ..., "table": [...]}``, JSON-ready.
    """
    if grid not in (*_GRIDS, "none"):
        raise InputError(f"grid: expected one of paper, quick, none; got {grid!r}")
    valid = demos.valid
    episode_ids = np.broadcast_to(np.arange(valid.shape[0])[:, None], valid.shape)[valid]
    result = grid_search(
        demos.obs[valid],
        demos.actions[valid],
        demos.masks[valid],
        episode_ids,
        grid=_GRIDS.get(grid, "none"),
        base=BCConfig(seed=seed) if base is None else base,
        progress=progress,
    )
    save_bc(result.model, result.config, directory)
    return _json_safe({"best": result.best, "table": result.table})


def train_bc_features_from_demos(
    demos, dataset, directory: str, config: BCConfig, progress: bool = True
) -> dict[str, Any]:
    """``bc_features``: the BC network of ``config`` trained on the IRL agent's lookahead
    features instead of the observation, saved to ``directory`` (policy spec ``bc:DIR``).

    It separates "has a lookahead" from "learned a reward": the same inputs the IRL agent's
    modules read, the same network and training as BC, no modular reward.

    Args:
      demos: the demonstration set (its episode structure).
      dataset: ``features.features_of_demos(demos)``.
      directory: the checkpoint folder.
      config: the network and training settings (the study uses BC's grid choice).

    Returns:
      ``{"best": ..., "table": [...]}``, JSON-ready.
    """
    from excavator_jax.agents.bc.agent import lookahead_inputs

    valid = np.asarray(demos.valid)
    episode_ids = np.broadcast_to(np.arange(valid.shape[0])[:, None], valid.shape)[valid]
    inputs = lookahead_inputs(
        *(np.asarray(x, np.float32) for x in (dataset.spatial, dataset.temporal))
    )
    result = grid_search(
        inputs[valid],
        demos.actions[valid],
        demos.masks[valid],
        episode_ids,
        grid="none",
        base=config,
        progress=progress,
    )
    save_bc(result.model, result.config, directory, inputs="lookahead")
    return _json_safe({"best": result.best, "table": result.table})
