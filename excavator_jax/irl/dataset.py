"""The feature dataset that the modular-IRL likelihood is computed on.

The lookahead (``excavator_jax.irl.features``) turns every demonstrated timestep into a small tensor of
psychological distances, one row per action and one column per scene object. The likelihood never
looks at the simulator again: ``theta`` only enters through ``gamma ** d`` and the softmax, so the
features are computed once per demonstration set and inference runs on this container alone.
"""

from __future__ import annotations

from typing import NamedTuple

import jax

#: Names of the scene objects a module may refer to, in the order of the last feature axis:
#: the rock, the rover and the dump area (the paper's), the joints' range ends
#: (``joint_limits``), the machine's own cab and tracks (``body``) and the truck's bed and cab.
OBJECTS: tuple[str, ...] = ("rock", "rover", "dump", "joint_limits", "body", "truck")

#: The kinds of psychological distance a module may use. ``"path"`` is the dump area's alone:
#: the time to bring the bucket there along the shortest collision-free way (``irl.path``).
DISTANCES: tuple[str, ...] = ("spatial", "temporal", "path")

#: The objects each distance is defined for (every object where a distance is not named).
DISTANCE_OBJECTS: dict[str, tuple[str, ...]] = {"path": ("dump",)}


class FeatureDataset(NamedTuple):
    """Lookahead features of demonstrated timesteps, padded to a common episode length.

    Attributes:
      spatial: ``(E, T, A, K)`` float32, metres (``joint_limits``: radians). After holding
        action ``a`` through the lookahead (``features.LookaheadConfig.spatial_step``): the
        Euclidean distance from the bucket's reference point to object ``k``'s surface (0 inside)
        for the rock, the rover and the dump area; the whole arm's clearance from the machine's
        cab and tracks for ``body``, from the truck for ``truck``; the smallest margin of any
        joint to either end of its range for ``joint_limits``. Never negative.
      temporal: ``(E, T, A, K)`` float32, decisions. Time until first contact with object ``k``
        (for ``joint_limits``: a joint reaching a range end) while holding action ``a``, linearly
        interpolated between lookahead steps; ``horizon + 1`` when it does not happen within the
        lookahead. For the dump area: the estimated time until arrival, extrapolated beyond the
        lookahead from the bucket's closing speed (``LookaheadConfig.arrival_cap`` when it is
        not closing in).
      allowed: ``(E, T, A)`` bool. Actions the environment allowed at that timestep.
      actions: ``(E, T)`` int32. The demonstrated action.
      valid: ``(E, T)`` bool. False on padding after the episode ended.
      path: ``(E, T, A)`` float32, decisions, or None (computed only for modules that read
        it). The dump area's path distance where action ``a`` leads (``path.PathConfig.step``
        decisions): the time to bring the bucket into it along the shortest collision-free
        way (``irl.path``); ``PathConfig.unreachable`` where the pose is off the field.
    """

    spatial: jax.Array
    temporal: jax.Array
    allowed: jax.Array
    actions: jax.Array
    valid: jax.Array
    path: jax.Array | None = None
