"""Training one BC network: Adam on minibatches, early stopping on held-out episodes.

Training minimises the cross-entropy to the demonstrated actions, stops early on held-out
demonstration *episodes* and restores the best validation checkpoint. A whole training run
(every epoch, every minibatch, the early-stopping bookkeeping) is one ``lax.while_loop`` over
epochs around one ``lax.scan`` over minibatches, so it compiles once per network shape and runs
without returning to Python. Dropout rate and learning rate are traced arrays (the learning rate
injected into Adam's state with ``optax.inject_hyperparams``), and so are the epoch limit and the
patience (the histories have room for :func:`epoch_capacity` epochs), so configurations of one
shape run one after another without recompiling, or together under ``jax.vmap``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from excavator_jax.agents.bc.data import _prepare, _Split, _validate
from excavator_jax.agents.bc.model import MLP
from excavator_jax.core.errors import InputError
from excavator_jax.core.keys import split_seed

__all__ = ["BCConfig", "epoch_capacity", "train_bc"]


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
                raise InputError(f"{name}: must be a positive integer, got {value!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise InputError(f"dropout: must lie in [0, 1), got {self.dropout!r}")
        if not self.learning_rate > 0.0:
            raise InputError(f"learning_rate: must be positive, got {self.learning_rate!r}")
        if not 0.0 < self.val_fraction < 1.0:
            raise InputError(f"val_fraction: must lie in (0, 1), got {self.val_fraction!r}")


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
    train_loss: jax.Array  # (capacity,) float32, mean minibatch loss (NaN: not run)
    val_loss: jax.Array  # (capacity,) float32
    val_accuracy: jax.Array  # (capacity,) float32


class _RunOut(NamedTuple):
    best: nnx.State  # restored best model state
    epochs: jax.Array  # () int32, epochs run
    best_epoch: jax.Array  # () int32
    train_loss: jax.Array  # (capacity,)
    val_loss: jax.Array  # (capacity,)
    val_accuracy: jax.Array  # (capacity,)
    final_train_loss: jax.Array  # () eval-mode cross-entropy of ``best`` on the training set


class _Shape(NamedTuple):
    """Everything static about a run: it keys the compiled-program cache."""

    in_features: int
    width: int
    depth: int
    batch_size: int
    num_batches: int
    epoch_capacity: int


def epoch_capacity(max_epochs: int) -> int:
    """Room for ``max_epochs`` in a run's histories: 512, or the next power of two above (runs
    with limits under one capacity share their compiled program)."""
    return max(512, 1 << (int(max_epochs) - 1).bit_length())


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


def _first_loop(model_state, opt_state, key, capacity: int) -> _Loop:
    """The epoch loop's carry before the first epoch: no best yet, empty histories."""
    nan = jnp.full(capacity, jnp.nan, jnp.float32)
    return _Loop(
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


def _after_epoch(c: _Loop, model_state, opt_state, key, losses, val_loss, val_acc) -> _Loop:
    """The carry after epoch ``c.epoch``: its states, its minibatch ``losses`` and validation
    metrics in the histories, and the best model so far (kept on a lower validation loss)."""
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


def _make_run_fn(shape: _Shape):
    """``run(model_state, opt_state, dropout_rate, key, split, max_epochs, patience) -> _RunOut``,
    pure and vmappable (``max_epochs`` at most ``shape.epoch_capacity``).

    One whole training run with early stopping: a ``while_loop`` over epochs (it ends at
    ``max_epochs`` or after ``patience`` epochs without improvement) around a ``scan`` over the
    minibatches of one shuffled epoch. Under ``vmap`` the loop runs until the last member stops;
    members that have stopped are frozen by the batched predicate, so each member's result equals
    its own unbatched run.
    """
    model_def, opt_def = _graphdefs(shape)
    bs, nb = shape.batch_size, shape.num_batches

    def run(model_state, opt_state, dropout_rate, key, data: _Split, max_epochs, patience):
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
            return _after_epoch(c, model_state, opt_state, key, losses, val_loss, val_acc)

        def keep_going(c: _Loop):
            return (c.epoch < max_epochs) & (c.bad_epochs < patience)

        init = _first_loop(model_state, opt_state, key, shape.epoch_capacity)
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
        run = jax.vmap(run, in_axes=(0, 0, 0, 0, None, None, None))
    return jax.jit(init), jax.jit(run)


def _shape_of(config: BCConfig, in_features: int, n_train: int) -> _Shape:
    batch_size = min(config.batch_size, n_train)
    return _Shape(
        in_features=in_features,
        width=config.width,
        depth=config.depth,
        batch_size=batch_size,
        num_batches=n_train // batch_size,
        epoch_capacity=epoch_capacity(config.max_epochs),
    )


def _limits(config: BCConfig) -> tuple[np.int32, np.int32]:
    """``(max_epochs, patience)``, the run's traced stopping limits."""
    return np.int32(config.max_epochs), np.int32(config.patience)


def _keys(config: BCConfig):
    """``(init_key, train_key)`` derived from the seed."""
    return split_seed(config.seed)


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
      actions: ``(N,)`` int demonstrated actions in ``0 .. NUM_ACTIONS - 1``.
      mask: ``(N, NUM_ACTIONS)`` bool allowed actions (the demonstrated action allowed).
      episode_ids: ``(N,)`` int episode of each timestep (at least 2 distinct).
      config: Hyperparameters.

    Returns:
      ``(model, history)``: the ``MLP`` restored at its lowest validation cross-entropy, and a dict
      with per-epoch ``train_loss`` (mean dropout minibatch loss), ``val_loss``,
      ``val_accuracy`` (``(epochs,)`` numpy arrays), ``epochs``, ``best_epoch`` (0-based),
      ``best_val_loss``, ``best_val_accuracy`` and ``final_train_loss`` (eval-mode training
      cross-entropy of the returned model).

    Raises:
      InputError: naming the field of the data contract that is violated.
    """
    demos = _validate(obs, actions, mask, episode_ids)
    prep = _prepare(demos, config.val_fraction, config.seed)
    shape = _shape_of(config, demos.obs.shape[1], prep.n_train)
    init, run = _compiled(shape, False)
    init_key, train_key = _keys(config)
    lr = jnp.float32(config.learning_rate)
    model_state, opt_state = init(init_key, lr, prep.obs_mean, prep.obs_std)
    out = run(
        model_state, opt_state, jnp.float32(config.dropout), train_key, prep.split, *_limits(config)
    )
    model = nnx.merge(_graphdefs(shape)[0], out.best)
    return model, _history(out)
