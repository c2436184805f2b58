"""Static settings of the environment, in one place below everything that needs them.

The scenario sampler (the rover's path over a whole episode) and the environment both read the
episode's timing from :class:`EnvConfig`, so the duration of an episode has one source.
"""

from __future__ import annotations

import dataclasses

from excavator_jax.core.errors import InputError
from excavator_jax.core.names import DYNAMICS, MASKS
from excavator_jax.sim import terrain

__all__ = ["DYNAMICS", "MASKS", "EnvConfig"]


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static settings of the environment.

    Attributes:
      decision_dt: seconds one action is held.
      max_decisions: episode limit (the paper's 150 timesteps).
      mask_margin: metres of clearance an action must keep at the end of the next decision to
        be allowed. It covers what the one-pose check cannot see: the servos' lag (the arm
        keeps moving for a few hundredths of a second after an action ends) and the swept
        motion between the decision's substeps.
      terrain: terrain grid and crater model.
      mask: which colliders the action mask keeps the arm away from, one of :data:`MASKS`
        (``env.MASK_COLLIDERS`` lists them). It is the default of every episode; a run may give
        each episode its own (``env.reset(scenario, mask=...)``), at no extra compilation.
      dynamics: the machine, one of :data:`DYNAMICS`: ``"servo"`` (the paper's protocol: the
        arm moves at the commanded speed) or ``"hydraulic"`` (gravity, valve lag, flow and
        pressure limits, each episode's payload; ``sim.hydraulics``).
    """

    decision_dt: float = 0.1
    max_decisions: int = 150
    mask_margin: float = 0.15
    terrain: terrain.TerrainConfig = terrain.TerrainConfig()
    mask: str = "oracle"
    dynamics: str = "servo"

    def __post_init__(self) -> None:
        if self.mask not in MASKS:
            raise InputError(f"mask: expected one of {', '.join(MASKS)}, got {self.mask!r}")
        if self.dynamics not in DYNAMICS:
            raise InputError(
                f"dynamics: expected one of {', '.join(DYNAMICS)}, got {self.dynamics!r}"
            )

    @property
    def episode_seconds(self) -> float:
        """Longest episode, seconds: ``max_decisions`` decisions of ``decision_dt``."""
        return round(self.max_decisions * self.decision_dt, 12)  # 15.0, not 15.000000000000002
