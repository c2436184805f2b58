"""Behaviour cloning (BC): the paper's baseline policy, in small modules.

* ``model``: the MLP from an observation to masked action logits;
* ``data``: the per-timestep data contract, its validation and the split by episode;
* ``train``: one training run with early stopping (``BCConfig``, ``train_bc``);
* ``grid``: the paper's hyperparameter grid search (``grid_search``, ``train_bc_from_demos``);
* ``checkpoint``: ``save_bc`` / ``load_bc``;
* ``agent``: the trained network as a ``Policy`` (``bc_policy``; ``bc_template``, an untrained
  one of a shape, for a ``policy.SharedProgram`` built before training).

Every public name is importable from ``excavator_jax.agents.bc`` as before the split.
"""

from excavator_jax.agents.bc.agent import (
    BCAct,
    bc_action_fn,
    bc_greedy,
    bc_logits,
    bc_policy,
    bc_sample,
    bc_template,
    lookahead_inputs,
)
from excavator_jax.agents.bc.checkpoint import INPUTS, bc_inputs, load_bc, save_bc
from excavator_jax.agents.bc.data import split_episodes
from excavator_jax.agents.bc.grid import (
    PAPER_GRID,
    QUICK_GRID,
    BCGrid,
    GridResult,
    grid_search,
    grid_shapes,
    train_bc_features_from_demos,
    train_bc_from_demos,
)
from excavator_jax.agents.bc.model import MLP, NUM_ACTIONS, ObsStat, dropout, masked_logits
from excavator_jax.agents.bc.train import BCConfig, train_bc
from excavator_jax.irl.likelihood import MASKED_LOGIT

__all__ = [
    "INPUTS",
    "MASKED_LOGIT",
    "MLP",
    "NUM_ACTIONS",
    "PAPER_GRID",
    "QUICK_GRID",
    "BCAct",
    "BCConfig",
    "BCGrid",
    "GridResult",
    "ObsStat",
    "bc_action_fn",
    "bc_inputs",
    "bc_greedy",
    "bc_logits",
    "bc_policy",
    "bc_sample",
    "bc_template",
    "dropout",
    "grid_search",
    "grid_shapes",
    "load_bc",
    "lookahead_inputs",
    "masked_logits",
    "save_bc",
    "split_episodes",
    "train_bc",
    "train_bc_features_from_demos",
    "train_bc_from_demos",
]
