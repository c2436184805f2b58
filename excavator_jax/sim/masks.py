"""The action-mask variants: which colliders each keeps the arm away from, per episode.

``EnvConfig.mask`` names a variant (``names.MASKS``); an episode carries the flags of the
colliders its variant checks (``State.checked``), so the episodes of one batch may differ.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from excavator_jax.core.errors import InputError
from excavator_jax.core.names import NOOP
from excavator_jax.sim import collision
from excavator_jax.sim.config import MASKS

__all__ = ["MASK_COLLIDERS", "allowed_actions", "checked_colliders", "episode_checked"]


#: The colliders each action-mask variant (``EnvConfig.mask``) keeps the arm away from. The
#: machine's own body is masked wherever the truck is (``oracle``, ``no_rover``,
#: ``no_obstacles``): like the truck it is part of the worksite the operator's machine protects,
#: not one of the paper's obstacles; ``limits`` masks joint ranges only.
MASK_COLLIDERS: dict[str, tuple[str, ...]] = {
    "oracle": collision.COLLIDERS,
    "no_rover": tuple(c for c in collision.COLLIDERS if c != "rover"),
    "no_obstacles": tuple(c for c in collision.COLLIDERS if c not in ("rock", "rover")),
    "limits": (),
}
assert set(MASK_COLLIDERS) == set(MASKS)


def checked_colliders(mask) -> np.ndarray:
    """``(len(COLLIDERS),)`` bool: the colliders mask variant ``mask`` (a name of ``MASKS``) checks.

    Raises:
      InputError: an unknown variant.
    """
    if mask not in MASK_COLLIDERS:
        raise InputError(f"mask: expected one of {', '.join(MASKS)}, got {mask!r}")
    return np.array([c in MASK_COLLIDERS[mask] for c in collision.COLLIDERS])


def episode_checked(masks, n: int) -> np.ndarray | None:
    """``(n, len(COLLIDERS))`` bool: the colliders the mask variants of ``n`` episodes check (a
    name of ``MASKS`` for all, one name per episode, or the flags themselves; see
    ``rollout.ChunkRunner``)."""
    if masks is None:
        return None
    if isinstance(masks, str):
        return np.tile(checked_colliders(masks), (n, 1))
    masks = np.asarray(masks)
    if masks.dtype.kind in "US":
        masks = np.stack([checked_colliders(str(m)) for m in masks.reshape(-1)])
    if masks.shape != (n, len(collision.COLLIDERS)) or masks.dtype.kind not in "bu":
        raise InputError(
            f"masks: expected {n} mask names or a ({n}, {len(collision.COLLIDERS)}) bool array, got "
            f"shape {masks.shape} of {masks.dtype}"
        )
    return masks.astype(bool)


def allowed_actions(clear, within, checked, margin: float):
    """``(A,)`` bool: the actions whose poses keep ``margin`` metres from the ``checked``
    colliders (``clear``: ``(A, P, len(COLLIDERS))``, the clearances of each action's ``P``
    poses) and stay ``within`` the joint ranges; the no-op always."""
    safe = jnp.all((clear > margin) | ~checked, axis=(-2, -1))
    return (within & safe).at[NOOP].set(True)
