"""The feature dataset that the modular-IRL likelihood is computed on.

The lookahead (``excavator_jax.features``) turns every demonstrated timestep into a small tensor of
psychological distances, one row per action and one column per scene object. The likelihood never
looks at the simulator again: ``theta`` only enters through ``gamma ** d`` and the softmax, so the
features are computed once per demonstration set and inference runs on this container alone.
"""

from __future__ import annotations

from typing import NamedTuple

import jax

#: Names of the scene objects a module may refer to, in the order of the last feature axis.
OBJECTS: tuple[str, ...] = ("rock", "rover", "dump")

#: The kinds of psychological distance a module may use.
DISTANCES: tuple[str, ...] = ("spatial", "temporal")


class FeatureDataset(NamedTuple):
    """Lookahead features of demonstrated timesteps, padded to a common episode length.

    Attributes:
      spatial: ``(E, T, A, K)`` float32, metres. Euclidean distance from the bucket's reference
        point to object ``k`` (its surface; 0 inside) after holding action ``a`` through the
        lookahead (``features.LookaheadConfig.spatial_step``).
      temporal: ``(E, T, A, K)`` float32, decisions. Time until first contact with object ``k``
        (for the dump area: arrival) while holding action ``a``, linearly interpolated between
        lookahead steps; ``horizon + 1`` when it does not happen within the lookahead.
      mask: ``(E, T, A)`` bool. Actions the environment allowed at that timestep.
      actions: ``(E, T)`` int32. The demonstrated action.
      valid: ``(E, T)`` bool. False on padding after the episode ended.
    """

    spatial: jax.Array
    temporal: jax.Array
    mask: jax.Array
    actions: jax.Array
    valid: jax.Array
