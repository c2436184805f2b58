"""NUTS's settings: how chains run, which warm-up and integrator, and :class:`NUTSConfig`.

One frozen, validated object holds everything a sampler is built with, so that the fit, the
sampler and calibration take the same settings under the same names.
"""

from __future__ import annotations

import dataclasses

from blackjax.mcmc import integrators

from excavator_jax.core.errors import InputError

__all__ = ["ADAPTATIONS", "CHAIN_METHODS", "INTEGRATORS", "NUTSConfig"]

#: How :func:`run_nuts` runs chains: ``"map"`` (``lax.map``, one after the other), ``"vmap"``, or
#: ``"devices"`` (the chains split over ``jax.devices()``, each share by ``lax.map``).
CHAIN_METHODS = ("map", "vmap", "devices")

#: Warm-ups of :func:`run_nuts`: ``"laplace"`` (mode, Laplace metric, short adaptation) and
#: ``"window"`` (BlackJAX's Stan window adaptation).
ADAPTATIONS = ("laplace", "window")

#: Integrators of the NUTS trajectories, and the gradient evaluations each of their steps takes:
#: leapfrog (velocity Verlet, NUTS's usual), and the two- and three-stage palindromic
#: integrators of McLachlan (1995) and Yoshida (1990), whose smaller energy error allows longer
#: steps. (NumPyro offers only the first.)
INTEGRATORS = {
    "velocity_verlet": (integrators.velocity_verlet, 1),
    "mclachlan": (integrators.mclachlan, 2),
    "yoshida": (integrators.yoshida, 3),
}


@dataclasses.dataclass(frozen=True)
class NUTSConfig:
    """How NUTS runs: its lengths, its warm-up, its metric, its integrator and its chains.

    Attributes:
      warmup: warm-up NUTS iterations per chain (discarded; after the mode search of
        ``"laplace"``).
      samples: draws kept per chain (rounded up to a multiple of ``blocks`` for the run).
      blocks: sampling blocks, one compiled call each (a progress bar advances between them).
      chain_method: one of :data:`CHAIN_METHODS`. ``"map"`` is the default on CPU: a vmapped
        NUTS step turns every data-dependent ``while`` into masked work for all chains and waits
        for the slowest one.
      adaptation: one of :data:`ADAPTATIONS`.
      mode_steps: L-BFGS iterations before a ``"laplace"`` warm-up (0: start where the chain
        is, with an identity metric).
      dense_mass: adapt a dense inverse mass matrix (else diagonal).
      target_acceptance: target of the step-size adaptation, in (0, 1).
      integrator: one of :data:`INTEGRATORS`.

    Raises:
      InputError: a setting out of its range or not among its choices.
    """

    warmup: int = 200
    samples: int = 1000
    blocks: int = 1
    chain_method: str = "map"
    adaptation: str = "laplace"
    mode_steps: int = 50
    dense_mass: bool = True
    target_acceptance: float = 0.8
    integrator: str = "velocity_verlet"

    def __post_init__(self) -> None:
        choices = {
            "chain_method": CHAIN_METHODS,
            "adaptation": ADAPTATIONS,
            "integrator": tuple(INTEGRATORS),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise InputError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.warmup < 1 or self.samples < 1 or self.mode_steps < 0:
            raise InputError(
                f"need warmup >= 1, samples >= 1 and mode_steps >= 0; got {self.warmup}, "
                f"{self.samples}, {self.mode_steps}"
            )
        if not 0 < self.target_acceptance < 1:
            raise InputError(f"need 0 < target_acceptance < 1, got {self.target_acceptance}")

    def replace(self, **settings) -> NUTSConfig:
        """This configuration with ``settings`` (its fields by name) changed.

        Raises:
          InputError: a name that is not a setting of NUTS, or a value out of range.
        """
        unknown = sorted(set(settings) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise InputError(f"NUTS has no setting {', '.join(unknown)}")
        return dataclasses.replace(self, **settings)
