"""Modules of the modular reward: which objects a subtask cares about, and how.

A module is data, not code. Each module ``n`` contributes ``r_n * u_n * sum_o gamma_n ** d_o`` to
``Q(s, a)``, where ``d_o`` is the chosen psychological distance to each of its objects after taking
action ``a``. The weight ``r_n`` and discount ``gamma_n`` are inferred; the objects, the sign of the
unit reward and the distance kind are configuration. Users add a module by constructing another
:class:`Module`; nothing in the library has to change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from excavator_jax.core.errors import InputError
from excavator_jax.core.names import MODULE_NAMES
from excavator_jax.irl.dataset import DISTANCE_OBJECTS, DISTANCES, OBJECTS

__all__ = [
    "Module",
    "available_modules",
    "default_modules",
    "module_from_dict",
    "module_to_dict",
    "modules_by_name",
]


@dataclass(frozen=True)
class Module:
    """One subtask of the modular reward.

    Attributes:
      name: Human-readable identifier, e.g. ``"obstacle_avoidance"``.
      objects: Names from :data:`excavator_jax.irl.dataset.OBJECTS` whose distances this module sums.
      unit_reward: Sign and size of the per-object reward: ``+1.0`` for a target, ``-1.0`` for an
        obstacle. Any finite value is accepted.
      distance: Which psychological distance the module discounts, one of
        :data:`excavator_jax.irl.dataset.DISTANCES` (``"spatial"``, metres, or radians for
        ``joint_limits``; ``"temporal"``, decisions; ``"path"``, decisions, the dump area's
        only: :data:`~excavator_jax.irl.dataset.DISTANCE_OBJECTS`).
    """

    name: str
    objects: tuple[str, ...]
    unit_reward: float
    distance: str

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"Module.name must be a non-empty string, got {self.name!r}")
        objects = self.objects
        if isinstance(objects, str) or not isinstance(objects, (tuple, list)):
            raise TypeError(
                f"Module.objects of {self.name!r} must be a tuple of object names, got {objects!r}"
            )
        # Lists from JSON are accepted and frozen into a tuple so the module stays hashable.
        object.__setattr__(self, "objects", tuple(objects))
        if not self.objects:
            raise InputError(f"Module.objects of {self.name!r} is empty; name at least one object")
        for obj in self.objects:
            if obj not in OBJECTS:
                raise InputError(
                    f"Module.objects of {self.name!r}: unknown object {obj!r}; "
                    f"known objects are {OBJECTS}"
                )
        if len(set(self.objects)) != len(self.objects):
            raise InputError(f"Module.objects of {self.name!r} repeats an object: {self.objects}")
        if self.distance not in DISTANCES:
            raise InputError(
                f"Module.distance of {self.name!r}: unknown distance {self.distance!r}; "
                f"known distances are {DISTANCES}"
            )
        defined = DISTANCE_OBJECTS.get(self.distance, OBJECTS)
        if any(obj not in defined for obj in self.objects):
            raise InputError(
                f"Module.objects of {self.name!r}: the {self.distance} distance is defined for "
                f"{defined} only, got {self.objects}"
            )
        try:
            unit_reward = float(self.unit_reward)
        except (TypeError, ValueError):
            raise InputError(
                f"Module.unit_reward of {self.name!r} must be a number, got {self.unit_reward!r}"
            ) from None
        if not math.isfinite(unit_reward):
            raise InputError(
                f"Module.unit_reward of {self.name!r} must be finite, got {unit_reward}"
            )
        object.__setattr__(self, "unit_reward", unit_reward)

    @property
    def object_indices(self) -> tuple[int, ...]:
        """Indices of :attr:`objects` along the last axis of the feature tensors."""
        return tuple(OBJECTS.index(obj) for obj in self.objects)


def default_modules() -> tuple[Module, ...]:
    """The paper's two modules.

    Returns:
      ``(obstacle_avoidance, targeted_placement)``: avoid the rock and the rover by temporal
      distance (time to collision) and approach the dump area by spatial distance.
    """
    return (
        Module("obstacle_avoidance", ("rock", "rover"), -1.0, "temporal"),
        Module("targeted_placement", ("dump",), +1.0, "spatial"),
    )


def available_modules() -> dict[str, Module]:
    """Every named module of the library, by name (the names ``fit --modules`` takes).

    * ``obstacle_avoidance``, ``targeted_placement``: the paper's two (:func:`default_modules`);
    * ``joint_limits``: keep the joints away from their range ends, by the smallest joint margin
      at the end of the lookahead (radians): the paper's Figure 4 failure, the boom driven to its
      minimum angle;
    * ``body``: keep the arm off the machine's own cab and tracks, by the time until it would
      touch them (decisions), as the obstacle module does for the rock and the rover;
    * ``progress``: arrive soon, by the estimated time until the bucket enters the dump area
      (decisions, extrapolated beyond the lookahead; ``features``): larger when it is nearer;
    * ``truck_clearance``: keep the arm off the truck, by its clearance from the truck's bed and
      cab at the end of the lookahead (metres). The mask keeps the arm off the truck in every
      variant but ``limits``; this module lets the reward see what the mask does;
    * ``path_placement``: approach the dump area along the free path, by the time to bring the
      bucket there along the shortest collision-free way (decisions, ``irl.path``): a potential
      without a pocket beside the rock or the truck.
    """
    modules = (
        *default_modules(),
        Module("joint_limits", ("joint_limits",), -1.0, "spatial"),
        Module("body", ("body",), -1.0, "temporal"),
        Module("progress", ("dump",), +1.0, "temporal"),
        Module("truck_clearance", ("truck",), -1.0, "spatial"),
        Module("path_placement", ("dump",), +1.0, "path"),
    )
    return {m.name: m for m in modules}


# The command line lists the names without importing this module (JAX comes with ``dataset``).
assert tuple(available_modules()) == MODULE_NAMES, "names.MODULE_NAMES must list them in order"


def modules_by_name(names) -> tuple[Module, ...]:
    """The modules of :func:`available_modules` named by ``names``, in that order.

    Args:
      names: a sequence of names, or one string of comma-separated names
        (``"obstacle_avoidance,targeted_placement,joint_limits"``).

    Raises:
      InputError: an empty list, a repeated name, or an unknown one (naming the known ones).
    """
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",")]
    names = list(names)
    known = available_modules()
    if not names or any(not n for n in names):
        raise InputError(f"modules: expected comma-separated names of {', '.join(known)}")
    unknown = [n for n in names if n not in known]
    if unknown:
        raise InputError(
            f"modules: unknown module {unknown[0]!r}; known modules are {', '.join(known)}"
        )
    if len(set(names)) != len(names):
        raise InputError(f"modules: a module is named twice in {','.join(names)}")
    return tuple(known[n] for n in names)


def module_to_dict(module: Module) -> dict[str, Any]:
    """A JSON-ready dict of a module (lists and floats only)."""
    return {
        "name": module.name,
        "unit_reward": float(module.unit_reward),
        "distance": module.distance,
        "objects": list(module.objects),
    }


def module_from_dict(d: dict[str, Any]) -> Module:
    """Inverse of :func:`module_to_dict`; validates like the constructor.

    Raises:
      InputError: When a key is missing or unknown, or a field is invalid.
    """
    fields = ("name", "objects", "unit_reward", "distance")
    missing = [k for k in fields if k not in d]
    if missing:
        raise InputError(f"module dict is missing field(s) {missing}: {d!r}")
    extra = sorted(set(d) - set(fields))
    if extra:
        raise InputError(f"module dict has unknown field(s) {extra}: {d!r}")
    return Module(
        name=d["name"],
        objects=tuple(d["objects"]),
        unit_reward=d["unit_reward"],
        distance=d["distance"],
    )
