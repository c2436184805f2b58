"""Behaviour cloning (BC): the paper's baseline policy.

A multilayer perceptron maps one observation to logits over the 7 discrete actions; actions the
environment masks out get a large negative logit, so neither the training loss nor the greedy or
sampled action ever puts mass on them. Training minimises the cross-entropy to the demonstrated
actions with Adam on minibatches, stops early on held-out demonstration *episodes* and restores the
best validation checkpoint. A whole training run (every epoch, every minibatch, the early-stopping
bookkeeping) is one ``lax.while_loop`` over epochs around one ``lax.scan`` over minibatches, so it
compiles once per network shape and runs without returning to Python.

The hyperparameter grid search of the paper (dropout x learning rate x width x depth, 81
configurations) compiles one program per network shape: dropout rate and learning rate are traced
arrays (dropout written by hand with ``jax.random.bernoulli``, the learning rate injected into
Adam's state with ``optax.inject_hyperparams``), so the configurations of one shape can run one
after another without recompiling, or together under ``jax.vmap`` (``vectorized=True``).

Data contract (per demonstrated timestep, ``N`` timesteps in all, ``D`` observation features):

- ``obs``: ``(N, D)`` float, finite;
- ``actions``: ``(N,)`` int in ``0 .. NUM_ACTIONS - 1``, the demonstrated action;
- ``mask``: ``(N, NUM_ACTIONS)`` bool, the actions the environment allowed (the demonstrated
  action must be allowed);
- ``episode_ids``: ``(N,)`` int, the demonstration episode each timestep belongs to (at least two
  distinct episodes, so that some can be held out for validation).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import os
from collections.abc import Sequence
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from tqdm.auto import tqdm

from excavator_jax import fileio

#: Number of discrete actions: boom up/down, stick in/out, cab left/right, no movement.
NUM_ACTIONS: int = 7

#: Logit given to masked actions. Finite (not ``-inf``) so that a fully masked row still gives a
#: finite loss and no NaN gradients; ``exp(-1e9)`` is exactly 0 in float32.
MASKED_LOGIT: float = -1e9

#: Standard deviations below this are treated as 1 when normalising (constant features).
_MIN_STD: float = 1e-6

#: Checkpoint format version written to ``config.json``.
_CHECKPOINT_VERSION: int = 1


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """Hyperparameters of one BC training run.

    The defaults of the network and optimiser are the paper's grid-search choice (width 256,
    depth 3, dropout 0.1, learning rate 1e-4). The paper does not report batch size, epoch budget,
    early stopping or the validation split; those defaults are ours.

    Attributes:
      width: Units per hidden layer.
      depth: Number of hidden layers (each ``Linear -> ReLU -> dropout``).
      dropout: Dropout rate of every hidden layer during training, in ``[0, 1)``.
      learning_rate: Adam step size.
      batch_size: Minibatch size, timesteps (capped at the number of training timesteps).
      max_epochs: Upper bound on passes over the training timesteps.
      patience: Stop after this many epochs without a new lowest validation cross-entropy.
      val_fraction: Fraction of demonstration *episodes* held out for early stopping and model
        selection (at least one episode is held out and at least one kept for training).
      seed: Seeds the episode split, the initialisation, the minibatch order and dropout.
    """

    width: int = 256
    depth: int = 3
    dropout: float = 0.1
    learning_rate: float = 1e-4
    batch_size: int = 128
    max_epochs: int = 100
    patience: int = 10
    val_fraction: float = 0.2
    seed: int = 0

    def __post_init__(self):
        for name in ("width", "depth", "batch_size", "max_epochs", "patience"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name}: must be a positive integer, got {value!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout: must lie in [0, 1), got {self.dropout!r}")
        if not self.learning_rate > 0.0:
            raise ValueError(f"learning_rate: must be positive, got {self.learning_rate!r}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction: must lie in (0, 1), got {self.val_fraction!r}")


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


# --------------------------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------------------------


class ObsStat(nnx.Variable):
    """Non-trainable observation statistic (mean or std); carried by checkpoints, never updated."""


def dropout(x: jax.Array, rate: jax.Array | float, key: jax.Array | None) -> jax.Array:
    """Inverted dropout whose rate may be a traced array (``nnx.Dropout`` needs a Python float).

    Args:
      x: Activations, any shape.
      rate: Scalar drop probability in ``[0, 1)``; may be traced (vmapped over configurations).
      key: PRNG key, or ``None`` for evaluation (identity).

    Returns:
      ``x`` with each entry zeroed with probability ``rate`` and the rest scaled by
      ``1 / (1 - rate)``; ``rate = 0`` keeps every entry (``uniform < 1`` always holds).
    """
    if key is None:
        return x
    keep_prob = 1.0 - rate
    keep = jax.random.bernoulli(key, keep_prob, x.shape)
    return jnp.where(keep, x / keep_prob, 0.0)


def masked_logits(logits: jax.Array, mask: jax.Array | None) -> jax.Array:
    """Replace the logits of disallowed actions by ``MASKED_LOGIT``.

    Args:
      logits: ``(..., A)`` float.
      mask: ``(..., A)`` bool, True where allowed; ``None`` allows every action.

    Returns:
      ``(..., A)`` float.
    """
    if mask is None:
        return logits
    return jnp.where(mask, logits, MASKED_LOGIT)


class MLP(nnx.Module):
    """Observation -> masked action logits.

    ``(obs - mean) / std``, then ``depth`` hidden layers ``Linear(width) -> ReLU -> dropout``,
    then ``Linear(NUM_ACTIONS)``. The normalisation statistics are ``ObsStat`` variables (not
    ``nnx.Param``), so the optimiser leaves them alone and a checkpoint carries them.

    Args:
      in_features: ``D``, observation features.
      width: Units per hidden layer.
      depth: Number of hidden layers.
      rngs: Initialisation randomness (``params`` stream).
      obs_mean: ``(D,)`` training mean; zeros when omitted.
      obs_std: ``(D,)`` training standard deviation; ones when omitted.
      num_actions: Output logits.
    """

    def __init__(
        self,
        in_features: int,
        *,
        width: int,
        depth: int,
        rngs: nnx.Rngs,
        obs_mean: jax.Array | None = None,
        obs_std: jax.Array | None = None,
        num_actions: int = NUM_ACTIONS,
    ):
        mean = jnp.zeros(in_features) if obs_mean is None else jnp.asarray(obs_mean)
        std = jnp.ones(in_features) if obs_std is None else jnp.asarray(obs_std)
        self.obs_mean = ObsStat(mean.astype(jnp.float32))
        self.obs_std = ObsStat(std.astype(jnp.float32))
        sizes = [in_features] + [width] * depth
        self.hidden = nnx.List([nnx.Linear(a, b, rngs=rngs) for a, b in itertools.pairwise(sizes)])
        self.head = nnx.Linear(width, num_actions, rngs=rngs)

    def __call__(
        self,
        obs: jax.Array,
        mask: jax.Array | None = None,
        *,
        dropout_rate: jax.Array | float = 0.0,
        key: jax.Array | None = None,
    ) -> jax.Array:
        """Masked logits.

        Args:
          obs: ``(..., D)`` float.
          mask: ``(..., A)`` bool, or ``None`` for raw logits.
          dropout_rate: Scalar drop probability (training only; may be traced).
          key: PRNG key for dropout; ``None`` (the default) is evaluation mode, no dropout.

        Returns:
          ``(..., A)`` float32 logits, ``MASKED_LOGIT`` where the mask is False.
        """
        x = (obs - self.obs_mean[...]) / self.obs_std[...]
        keys = [None] * len(self.hidden) if key is None else jax.random.split(key, len(self.hidden))
        for layer, k in zip(self.hidden, keys):
            x = dropout(jax.nn.relu(layer(x)), dropout_rate, k)
        return masked_logits(self.head(x), mask)


# --------------------------------------------------------------------------------------------
# Input validation (host side, outside jit)
# --------------------------------------------------------------------------------------------


class _Demos(NamedTuple):
    obs: np.ndarray  # (N, D) float32
    actions: np.ndarray  # (N,) int32
    mask: np.ndarray  # (N, A) bool
    episode_ids: np.ndarray  # (N,) int64


def _validate(obs, actions, mask, episode_ids) -> _Demos:
    """Check the data contract; raise ``ValueError`` naming the offending field."""
    obs = np.asarray(obs)
    actions = np.asarray(actions)
    mask = np.asarray(mask)
    episode_ids = np.asarray(episode_ids)
    if obs.ndim != 2 or obs.shape[0] == 0 or obs.shape[1] == 0:
        raise ValueError(f"obs: expected a non-empty (N, D) array, got shape {obs.shape}")
    if not np.issubdtype(obs.dtype, np.floating):
        raise ValueError(f"obs: expected a float array, got dtype {obs.dtype}")
    if not np.all(np.isfinite(obs)):
        raise ValueError(f"obs: {np.size(obs) - np.isfinite(obs).sum()} entries are NaN or inf")
    n = obs.shape[0]
    if actions.shape != (n,):
        raise ValueError(f"actions: expected shape ({n},), got {actions.shape}")
    if not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"actions: expected an integer array, got dtype {actions.dtype}")
    if actions.min() < 0 or actions.max() >= NUM_ACTIONS:
        raise ValueError(
            f"actions: must lie in 0..{NUM_ACTIONS - 1}, got range "
            f"[{actions.min()}, {actions.max()}]"
        )
    if mask.shape != (n, NUM_ACTIONS):
        raise ValueError(f"mask: expected shape ({n}, {NUM_ACTIONS}), got {mask.shape}")
    if mask.dtype != np.bool_:
        raise ValueError(f"mask: expected a bool array, got dtype {mask.dtype}")
    masked_demo = ~mask[np.arange(n), actions]
    if masked_demo.any():
        first = int(np.flatnonzero(masked_demo)[0])
        raise ValueError(
            f"mask: the demonstrated action is masked at {int(masked_demo.sum())} timesteps "
            f"(first: index {first}, action {int(actions[first])})"
        )
    if episode_ids.shape != (n,):
        raise ValueError(f"episode_ids: expected shape ({n},), got {episode_ids.shape}")
    if not np.issubdtype(episode_ids.dtype, np.integer):
        raise ValueError(f"episode_ids: expected an integer array, got dtype {episode_ids.dtype}")
    if np.unique(episode_ids).size < 2:
        raise ValueError(
            "episode_ids: need at least 2 distinct episodes to hold some out for validation"
        )
    return _Demos(
        obs.astype(np.float32), actions.astype(np.int32), mask, episode_ids.astype(np.int64)
    )


def split_episodes(episode_ids, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic train/validation split by episode.

    Args:
      episode_ids: ``(N,)`` int.
      val_fraction: Fraction of distinct episodes to hold out (rounded, at least 1, at most all
        but one).
      seed: Seeds the permutation of the sorted distinct episode ids.

    Returns:
      ``(train_idx, val_idx)``: int arrays of timestep indices, each in increasing order.
    """
    episode_ids = np.asarray(episode_ids)
    episodes = np.unique(episode_ids)
    if episodes.size < 2:
        raise ValueError("episode_ids: need at least 2 distinct episodes for a validation split")
    n_val = int(np.clip(round(val_fraction * episodes.size), 1, episodes.size - 1))
    val_episodes = np.random.default_rng(seed).permutation(episodes)[:n_val]
    is_val = np.isin(episode_ids, val_episodes)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


class _Split(NamedTuple):
    """Device arrays of the training and validation timesteps."""

    train_obs: jax.Array  # (N_train, D) float32
    train_actions: jax.Array  # (N_train,) int32
    train_mask: jax.Array  # (N_train, A) bool
    val_obs: jax.Array  # (N_val, D) float32
    val_actions: jax.Array  # (N_val,) int32
    val_mask: jax.Array  # (N_val, A) bool


class _Loop(NamedTuple):
    """Carry of the epoch loop of one run."""

    epoch: jax.Array  # () int32, epochs completed
    model: nnx.State  # current model state
    opt: nnx.State  # current optimiser state
    best: nnx.State  # model state at the lowest validation loss so far
    best_loss: jax.Array  # () float32
    best_epoch: jax.Array  # () int32, -1 before the first epoch
    bad_epochs: jax.Array  # () int32, epochs since the last improvement
    key: jax.Array  # PRNG key
    train_loss: jax.Array  # (max_epochs,) float32, mean minibatch loss (NaN: not run)
    val_loss: jax.Array  # (max_epochs,) float32
    val_accuracy: jax.Array  # (max_epochs,) float32


class _RunOut(NamedTuple):
    best: nnx.State  # restored best model state
    epochs: jax.Array  # () int32, epochs run
    best_epoch: jax.Array  # () int32
    train_loss: jax.Array  # (max_epochs,)
    val_loss: jax.Array  # (max_epochs,)
    val_accuracy: jax.Array  # (max_epochs,)
    final_train_loss: jax.Array  # () eval-mode cross-entropy of ``best`` on the training set


class _Shape(NamedTuple):
    """Everything static about a run: it keys the compiled-program cache."""

    in_features: int
    width: int
    depth: int
    batch_size: int
    num_batches: int
    max_epochs: int
    patience: int


def _cross_entropy(logits, actions):
    return optax.softmax_cross_entropy_with_integer_labels(logits, actions).mean()


def _metrics(model: MLP, obs, actions, mask):
    """Eval-mode (no dropout) cross-entropy and accuracy of greedy masked actions."""
    logits = model(obs, mask)
    return _cross_entropy(logits, actions), jnp.mean(jnp.argmax(logits, -1) == actions)


def _make_optimizer(model: MLP, learning_rate) -> nnx.Optimizer:
    # inject_hyperparams keeps the step size in the optimiser state, so it can be a traced,
    # vmapped array rather than a constant baked into the program.
    tx = optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)
    return nnx.Optimizer(model, tx, wrt=nnx.Param)


def _graphdefs(shape: _Shape):
    """Graph definitions of the model and its optimiser (no arrays allocated)."""
    model, opt = nnx.eval_shape(lambda: _create(shape, jax.random.key(0), 1.0, None, None))
    return nnx.graphdef(model), nnx.graphdef(opt)


def _create(shape: _Shape, key, learning_rate, obs_mean, obs_std):
    model = MLP(
        shape.in_features,
        width=shape.width,
        depth=shape.depth,
        rngs=nnx.Rngs(params=key),
        obs_mean=obs_mean,
        obs_std=obs_std,
    )
    return model, _make_optimizer(model, learning_rate)


def _make_init_fn(shape: _Shape):
    """``init(key, learning_rate, obs_mean, obs_std) -> (model_state, opt_state)``, pure."""

    def init(key, learning_rate, obs_mean, obs_std):
        model, opt = _create(shape, key, learning_rate, obs_mean, obs_std)
        return nnx.state(model), nnx.state(opt)

    return init


def _make_run_fn(shape: _Shape):
    """``run(model_state, opt_state, dropout_rate, key, split) -> _RunOut``, pure and vmappable.

    One whole training run with early stopping: a ``while_loop`` over epochs (it ends at
    ``max_epochs`` or after ``patience`` epochs without improvement) around a ``scan`` over the
    minibatches of one shuffled epoch. Under ``vmap`` the loop runs until the last member stops;
    members that have stopped are frozen by the batched predicate, so each member's result equals
    its own unbatched run.
    """
    model_def, opt_def = _graphdefs(shape)
    bs, nb = shape.batch_size, shape.num_batches

    def run(model_state, opt_state, dropout_rate, key, data: _Split) -> _RunOut:
        n_train = data.train_obs.shape[0]

        def loss_fn(model, obs, actions, mask, key):
            logits = model(obs, mask, dropout_rate=dropout_rate, key=key)
            return _cross_entropy(logits, actions)

        def sgd_step(carry, xs):
            model_state, opt_state = carry
            idx, step_key = xs
            model = nnx.merge(model_def, model_state)
            opt = nnx.merge(opt_def, opt_state)
            loss, grads = nnx.value_and_grad(loss_fn)(
                model, data.train_obs[idx], data.train_actions[idx], data.train_mask[idx], step_key
            )
            opt.update(model, grads)
            return (nnx.state(model), nnx.state(opt)), loss

        def epoch(c: _Loop) -> _Loop:
            key, perm_key, drop_key = jax.random.split(c.key, 3)
            order = jax.random.permutation(perm_key, n_train)[: nb * bs].reshape(nb, bs)
            (model_state, opt_state), losses = jax.lax.scan(
                sgd_step, (c.model, c.opt), (order, jax.random.split(drop_key, nb))
            )
            val_loss, val_acc = _metrics(
                nnx.merge(model_def, model_state), data.val_obs, data.val_actions, data.val_mask
            )
            improved = val_loss < c.best_loss
            best = jax.tree.map(lambda new, old: jnp.where(improved, new, old), model_state, c.best)
            return _Loop(
                epoch=c.epoch + 1,
                model=model_state,
                opt=opt_state,
                best=best,
                best_loss=jnp.where(improved, val_loss, c.best_loss),
                best_epoch=jnp.where(improved, c.epoch, c.best_epoch),
                bad_epochs=jnp.where(improved, 0, c.bad_epochs + 1),
                key=key,
                train_loss=c.train_loss.at[c.epoch].set(losses.mean()),
                val_loss=c.val_loss.at[c.epoch].set(val_loss),
                val_accuracy=c.val_accuracy.at[c.epoch].set(val_acc),
            )

        def keep_going(c: _Loop):
            return (c.epoch < shape.max_epochs) & (c.bad_epochs < shape.patience)

        nan = jnp.full(shape.max_epochs, jnp.nan, jnp.float32)
        init = _Loop(
            epoch=jnp.int32(0),
            model=model_state,
            opt=opt_state,
            best=model_state,
            best_loss=jnp.float32(jnp.inf),
            best_epoch=jnp.int32(-1),
            bad_epochs=jnp.int32(0),
            key=key,
            train_loss=nan,
            val_loss=nan,
            val_accuracy=nan,
        )
        c = jax.lax.while_loop(keep_going, epoch, init)
        final_train_loss, _ = _metrics(
            nnx.merge(model_def, c.best), data.train_obs, data.train_actions, data.train_mask
        )
        return _RunOut(
            c.best,
            c.epoch,
            c.best_epoch,
            c.train_loss,
            c.val_loss,
            c.val_accuracy,
            final_train_loss,
        )

    return run


@functools.lru_cache(maxsize=64)
def _compiled(shape: _Shape, vectorized: bool):
    """Jitted ``(init, run)`` for one shape, vmapped over configurations when ``vectorized``.

    Cached so that a loop over configurations of one shape compiles once: hyperparameters that
    vary inside a shape group (dropout, learning rate, seed) are array arguments.
    """
    init, run = _make_init_fn(shape), _make_run_fn(shape)
    if vectorized:
        init = jax.vmap(init, in_axes=(0, 0, None, None))
        run = jax.vmap(run, in_axes=(0, 0, 0, 0, None))
    return jax.jit(init), jax.jit(run)


class _Prepared(NamedTuple):
    split: _Split
    obs_mean: jax.Array  # (D,) float32
    obs_std: jax.Array  # (D,) float32
    n_train: int
    n_val: int


def _prepare(demos: _Demos, val_fraction: float, seed: int) -> _Prepared:
    train_idx, val_idx = split_episodes(demos.episode_ids, val_fraction, seed)
    train_obs = demos.obs[train_idx]
    mean = train_obs.mean(0)
    std = train_obs.std(0)
    std = np.where(std < _MIN_STD, 1.0, std)
    split = _Split(
        *(
            jnp.asarray(a)
            for a in (
                train_obs,
                demos.actions[train_idx],
                demos.mask[train_idx],
                demos.obs[val_idx],
                demos.actions[val_idx],
                demos.mask[val_idx],
            )
        )
    )
    return _Prepared(split, jnp.asarray(mean), jnp.asarray(std), train_idx.size, val_idx.size)


def _shape_of(config: BCConfig, in_features: int, n_train: int) -> _Shape:
    batch_size = min(config.batch_size, n_train)
    return _Shape(
        in_features=in_features,
        width=config.width,
        depth=config.depth,
        batch_size=batch_size,
        num_batches=n_train // batch_size,
        max_epochs=config.max_epochs,
        patience=config.patience,
    )


def _keys(config: BCConfig):
    """``(init_key, train_key)`` derived from the seed."""
    return tuple(jax.random.split(jax.random.key(config.seed)))


def _history(out: _RunOut, i: int | None = None) -> dict[str, Any]:
    """Host-side history of run ``i`` of a (possibly batched) ``_RunOut``, trimmed to its epochs."""
    pick = (lambda a: np.asarray(a)) if i is None else (lambda a: np.asarray(a)[i])
    epochs = int(pick(out.epochs))
    best_epoch = int(pick(out.best_epoch))  # -1 only if every validation loss was NaN
    val_loss = pick(out.val_loss)[:epochs]
    val_acc = pick(out.val_accuracy)[:epochs]
    best_val_loss = float(val_loss[best_epoch]) if best_epoch >= 0 else float("nan")
    best_val_acc = float(val_acc[best_epoch]) if best_epoch >= 0 else float("nan")
    return {
        "train_loss": pick(out.train_loss)[:epochs],
        "val_loss": val_loss,
        "val_accuracy": val_acc,
        "epochs": epochs,
        "best_epoch": best_epoch,
        "best_val_loss": best_val_loss,
        "best_val_accuracy": best_val_acc,
        "final_train_loss": float(pick(out.final_train_loss)),
    }


def train_bc(obs, actions, mask, episode_ids, config: BCConfig = BCConfig()):
    """Train one BC policy with early stopping on held-out episodes.

    Args:
      obs: ``(N, D)`` float observations (finite).
      actions: ``(N,)`` int demonstrated actions in ``0 .. 6``.
      mask: ``(N, 7)`` bool allowed actions (the demonstrated action allowed).
      episode_ids: ``(N,)`` int episode of each timestep (at least 2 distinct).
      config: Hyperparameters.

    Returns:
      ``(model, history)``: the ``MLP`` restored at its lowest validation cross-entropy, and a dict
      with per-epoch ``train_loss`` (mean dropout minibatch loss), ``val_loss``,
      ``val_accuracy`` (``(epochs,)`` numpy arrays), ``epochs``, ``best_epoch`` (0-based),
      ``best_val_loss``, ``best_val_accuracy`` and ``final_train_loss`` (eval-mode training
      cross-entropy of the returned model).

    Raises:
      ValueError: naming the field of the data contract that is violated.
    """
    demos = _validate(obs, actions, mask, episode_ids)
    prep = _prepare(demos, config.val_fraction, config.seed)
    shape = _shape_of(config, demos.obs.shape[1], prep.n_train)
    init, run = _compiled(shape, False)
    init_key, train_key = _keys(config)
    lr = jnp.float32(config.learning_rate)
    model_state, opt_state = init(init_key, lr, prep.obs_mean, prep.obs_std)
    out = run(model_state, opt_state, jnp.float32(config.dropout), train_key, prep.split)
    model = nnx.merge(_graphdefs(shape)[0], out.best)
    return model, _history(out)


# --------------------------------------------------------------------------------------------
# Grid search
# --------------------------------------------------------------------------------------------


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
            ms, os_ = init(init_key, jnp.float32(c.learning_rate), prep.obs_mean, prep.obs_std)
            out = run(ms, os_, jnp.float32(c.dropout), train_key, prep.split)
            results.append((out.best, _history(out)))
        return results
    keys = [_keys(c) for c in configs]
    init_keys = jnp.stack([k[0] for k in keys])
    train_keys = jnp.stack([k[1] for k in keys])
    lrs = jnp.asarray([c.learning_rate for c in configs], jnp.float32)
    rates = jnp.asarray([c.dropout for c in configs], jnp.float32)
    ms, os_ = init(init_keys, lrs, prep.obs_mean, prep.obs_std)
    out = run(ms, os_, rates, train_keys, prep.split)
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
    # Loop, not vmap, by measurement (experiments/bench_bc_grid.py, 2-core CPU shared with other
    # jobs, paper grid on 2,000 timesteps, batch 128): the whole grid took 162 s looped vs 256 s
    # vmapped in one process; the width-256 depth-4 group took 26.7 s looped vs 55.8 s vmapped
    # (loop/vmap 0.48; one of three runs gave 1.76 under changing load). A vmapped while_loop runs
    # every member until the slowest stops (lr 1e-5 never stops early), and batched matmuls gain
    # nothing on a saturated CPU; vmap only won on the smallest shapes. It is kept for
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
      ValueError: naming the field of the data contract that is violated.
    """
    demos = _validate(obs, actions, mask, episode_ids)
    if isinstance(grid, str):
        if grid != "none":
            raise ValueError(f"grid: expected a BCGrid or 'none', got {grid!r}")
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


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------


def _flat_arrays(model: MLP) -> dict[str, np.ndarray]:
    return {
        "/".join(map(str, path)): np.asarray(var[...])
        for path, var in nnx.to_flat_state(nnx.state(model))
    }


def save_bc(model: MLP, config: BCConfig, directory: str | os.PathLike) -> None:
    """Write ``config.json`` (hyperparameters and input size) and ``params.npz`` (every variable,
    parameters and observation statistics) into ``directory``, each atomically.

    Args:
      model: A trained ``MLP``.
      config: The configuration it was trained with (``width`` and ``depth`` must match).
      directory: Created if missing.
    """
    directory = os.fspath(directory)
    os.makedirs(directory, exist_ok=True)
    in_features = int(model.obs_mean[...].shape[-1])
    if len(model.hidden) != config.depth or model.head.in_features != config.width:
        raise ValueError("config: width/depth do not match the model")
    meta = {
        "version": _CHECKPOINT_VERSION,
        "in_features": in_features,
        "num_actions": int(model.head.out_features),
        "config": dataclasses.asdict(config),
    }
    arrays = _flat_arrays(model)
    with fileio.atomic_open(os.path.join(directory, "params.npz"), "wb") as f:
        np.savez(f, **arrays)
    with fileio.atomic_open(os.path.join(directory, "config.json"), "w") as f:
        json.dump(meta, f, indent=2, sort_keys=True)


def load_bc(directory: str | os.PathLike) -> tuple[MLP, BCConfig]:
    """Read a checkpoint written by ``save_bc``.

    Returns:
      ``(model, config)``; the model gives identical logits to the one saved.

    Raises:
      ValueError: A file is missing or unreadable, has another version, or holds a field or a
        variable of the wrong type, shape or value (NaN, inf); the message names the file.
    """
    directory = os.fspath(directory)
    where = os.path.join(directory, "config.json")
    meta = fileio.read_json(where, "BC checkpoint")
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("version") != _CHECKPOINT_VERSION:
        raise ValueError(
            f"{where}: unsupported checkpoint version {meta.get('version')!r}, "
            f"expected {_CHECKPOINT_VERSION}"
        )
    missing = [k for k in ("in_features", "num_actions", "config") if k not in meta]
    if missing:
        raise ValueError(f"{where}: missing key(s) {', '.join(missing)}")
    for key in ("in_features", "num_actions"):
        value = meta[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{where}: {key}: expected a positive integer, got {value!r}")
    fields = meta["config"]
    if not isinstance(fields, dict):
        raise ValueError(f"{where}: config: expected an object, got {fields!r}")
    known = {f.name for f in dataclasses.fields(BCConfig)}
    for key, value in fields.items():
        if key not in known:
            raise ValueError(f"{where}: config: unknown field {key!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: config: {key}: expected a number, got {value!r}")
    try:
        config = BCConfig(**fields)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: config: {err}") from None
    arrays_path = os.path.join(directory, "params.npz")
    arrays = fileio.read_npz(arrays_path, "BC checkpoint")
    # Sizes come from config.json; check them against the arrays before building anything.
    layers = sum(1 for k in arrays if k.startswith("hidden/") and k.endswith("/kernel"))
    if config.depth != layers:
        raise ValueError(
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
        raise ValueError(f"{where}: sizes that give no model ({err})") from None
    graphdef, state = nnx.split(abstract)
    where = arrays_path
    flat = nnx.to_flat_state(state)
    expected = {"/".join(map(str, p)) for p, _ in flat}
    if expected != set(arrays):
        raise ValueError(
            f"{where}: variables {sorted(set(arrays) ^ expected)} missing or unexpected"
        )
    leaves = []
    for path, var in flat:
        name = "/".join(map(str, path))
        value = arrays[name]
        if value.shape != var.shape:
            raise ValueError(f"{where}: {name} has shape {value.shape}, expected {var.shape}")
        if not np.issubdtype(value.dtype, np.floating):
            raise ValueError(f"{where}: {name} has dtype {value.dtype}, expected floats")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{where}: {name} holds NaN or inf")
        leaves.append(var.replace(jnp.asarray(value, var.dtype)))
    state = nnx.from_flat_state([(p, v) for (p, _), v in zip(flat, leaves)])
    return nnx.merge(graphdef, state), config


# --------------------------------------------------------------------------------------------
# Acting
# --------------------------------------------------------------------------------------------


def bc_logits(graphdef: nnx.GraphDef, state: nnx.State, obs: jax.Array, mask: jax.Array):
    """Eval-mode masked logits, a pure function of arrays (jit- and vmap-able).

    Args:
      graphdef, state: ``nnx.split(model)``.
      obs: ``(..., D)`` float.
      mask: ``(..., A)`` bool.

    Returns:
      ``(..., A)`` float32, ``MASKED_LOGIT`` at disallowed actions.
    """
    return nnx.merge(graphdef, state)(obs, mask)


def bc_greedy(graphdef: nnx.GraphDef, state: nnx.State, obs: jax.Array, mask: jax.Array):
    """Greedy allowed action: ``(...,)`` int32 (0 if every action is masked)."""
    return jnp.argmax(bc_logits(graphdef, state, obs, mask), axis=-1).astype(jnp.int32)


def bc_sample(
    rng_key: jax.Array,
    graphdef: nnx.GraphDef,
    state: nnx.State,
    obs: jax.Array,
    mask: jax.Array,
    temperature: float = 1.0,
):
    """Action drawn from the softmax of the masked logits / ``temperature``: ``(...,)`` int32.

    Masked actions have probability exactly 0 (``exp(MASKED_LOGIT)`` underflows).
    """
    logits = bc_logits(graphdef, state, obs, mask) / temperature
    return jax.random.categorical(rng_key, logits, axis=-1).astype(jnp.int32)


def bc_action_fn(model: MLP, *, sample: bool = False):
    """A policy closure over the split model (not jitted; jit or vmap it as you need).

    Returns:
      ``action_fn(obs, mask) -> action`` (greedy), or with ``sample=True``
      ``action_fn(rng_key, obs, mask) -> action``; shapes as ``bc_greedy`` / ``bc_sample``.
    """
    graphdef, state = nnx.split(model)
    if sample:
        return lambda rng_key, obs, mask: bc_sample(rng_key, graphdef, state, obs, mask)
    return lambda obs, mask: bc_greedy(graphdef, state, obs, mask)


#: A four-configuration grid for quick runs (same stages and outputs as the paper grid).
QUICK_GRID = BCGrid(dropout=(0.1,), learning_rate=(1e-3, 1e-4), width=(64, 256), depth=(3,))

_GRIDS = {"paper": PAPER_GRID, "quick": QUICK_GRID}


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


def train_bc_from_demos(
    demos, directory: str, grid: str = "paper", seed: int = 0, progress: bool = True
) -> dict[str, Any]:
    """Grid-search (``"paper"``, ``"quick"`` or ``"none"``) and train BC on a demonstration set.

    The chosen model is saved to ``directory`` (``load_bc`` / policy spec ``bc:DIR``).

    Returns:
      ``{"best": ..., "table": [...]}``, JSON-ready.
    """
    if grid not in (*_GRIDS, "none"):
        raise ValueError(f"grid: expected one of paper, quick, none; got {grid!r}")
    valid = demos.valid
    episode_ids = np.broadcast_to(np.arange(valid.shape[0])[:, None], valid.shape)[valid]
    result = grid_search(
        demos.obs[valid],
        demos.actions[valid],
        demos.masks[valid],
        episode_ids,
        grid=_GRIDS.get(grid, "none"),
        base=BCConfig(seed=seed),
        progress=progress,
    )
    save_bc(result.model, result.config, directory)
    return _json_safe({"best": result.best, "table": result.table})


def bc_policy(directory: str, *, greedy: bool = True):
    """The BC agent of a checkpoint folder as a ``Policy`` (greedy by default: argmax of the
    masked logits, the usual way to deploy behaviour cloning; ``greedy=False`` samples)."""
    from excavator_jax.env import OBS_SIZE
    from excavator_jax.policies import Policy

    model, _ = load_bc(directory)
    shape = (int(model.obs_mean[...].shape[-1]), int(model.head.out_features))
    if shape != (OBS_SIZE, NUM_ACTIONS):
        raise ValueError(
            f"{os.path.join(directory, 'config.json')}: a model of {shape[0]} observation "
            f"features and {shape[1]} actions, expected {OBS_SIZE} and {NUM_ACTIONS}"
        )
    graphdef, state = nnx.split(model)

    def act(carry, env_state, key):
        if greedy:
            action = bc_greedy(graphdef, state, env_state.obs, env_state.mask)
        else:
            action = bc_sample(key, graphdef, state, env_state.obs, env_state.mask)
        return action.astype(jnp.int32), carry

    return Policy("bc", lambda env_state, key: (), act)
