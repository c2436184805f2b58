"""The teleoperator's key and gamepad bindings, importable without JAX.

``excavator-jax teleop --help`` lists them before anything imports JAX; the recorder
(``teleop_recorder``) and the window (``teleop_window``) act on them.
"""

from __future__ import annotations

import math

from excavator_jax.core.errors import InputError
from excavator_jax.core.names import ACTIONS, GAMEPAD_DEAD_ZONE, NOOP

__all__ = [
    "ABORT",
    "KEYMAP",
    "gamepad_action",
    "gamepad_help",
    "key_labels",
    "key_to_action",
    "keys_help",
]

#: Pseudo-action of the abort keys: stop without recording anything.
ABORT = -1

#: GLFW key codes (what GLFW's key callback receives).
_KEY_RIGHT, _KEY_LEFT, _KEY_DOWN, _KEY_UP = 262, 263, 264, 265
_KEY_SPACE, _KEY_ESCAPE, _KEY_BACKSPACE = 32, 256, 259

#: Key bindings: GLFW key code -> (key label, action index in ``ACTIONS``, or ``ABORT``).
#: Letters are their uppercase ASCII codes. These are the window's only keys: nothing else is
#: bound, so a key does only what ``keys_help`` says.
KEYMAP: dict[int, tuple[str, int]] = {
    ord("W"): ("W", 0),
    _KEY_UP: ("Up", 0),
    ord("S"): ("S", 1),
    _KEY_DOWN: ("Down", 1),
    ord("Q"): ("Q", 2),
    ord("E"): ("E", 3),
    ord("A"): ("A", 4),
    _KEY_LEFT: ("Left", 4),
    ord("D"): ("D", 5),
    _KEY_RIGHT: ("Right", 5),
    _KEY_SPACE: ("Space", NOOP),
    _KEY_ESCAPE: ("Esc", ABORT),
    _KEY_BACKSPACE: ("Backspace", ABORT),
}


def key_to_action(keycode: int | None) -> int | None:
    """The action index a GLFW key code selects, ``ABORT`` for the abort keys, else None."""
    if keycode is None:
        return None
    binding = KEYMAP.get(int(keycode))
    return None if binding is None else binding[1]


def key_labels(action: int) -> str:
    """The labels of the keys bound to ``action`` (an index in ``ACTIONS`` or ``ABORT``)."""
    return " / ".join(label for label, a in KEYMAP.values() if a == action)


def keys_help() -> str:
    """One line per action listing its keys, built from ``KEYMAP`` (for ``--help``)."""
    names = list(ACTIONS) + ["abort (nothing is written)"]
    lines = []
    for index, name in enumerate(names):
        action = ABORT if index == len(ACTIONS) else index
        lines.append(f"  {key_labels(action):<16} {name}")
    return "\n".join(lines)


def gamepad_action(
    left_x: float, left_y: float, right_y: float, dead_zone: float = GAMEPAD_DEAD_ZONE
) -> int | None:
    """The action a gamepad's sticks select, or None when both sticks are centred.

    Left stick: x swings (left / right), y moves the boom (pushed forward: up); right stick: y
    moves the stick (pushed forward: out, pulled back: in). Axes are GLFW's, in -1..1 with y
    negative forward. Of the deflections beyond ``dead_zone``, the strongest wins (ties: swing,
    then boom, then stick); a value that is not finite counts as centred.

    Raises:
      InputError: ``dead_zone`` is not in [0, 1).
    """
    if not 0.0 <= dead_zone < 1.0:
        raise InputError(f"dead zone: expected a value in [0, 1), got {dead_zone!r}")

    def value(v: float) -> float:
        v = float(v)
        return v if math.isfinite(v) else 0.0

    lx, ly, ry = value(left_x), value(left_y), value(right_y)
    candidates = (
        (abs(lx), 4 if lx < 0 else 5),
        (abs(ly), 0 if ly < 0 else 1),
        (abs(ry), 3 if ry < 0 else 2),
    )
    strength, action = max(candidates, key=lambda c: c[0])
    return action if strength > dead_zone else None


def gamepad_help() -> str:
    """The gamepad bindings, one line each (for ``--help``)."""
    return "\n".join(
        [
            "  left stick x     swing_left / swing_right",
            "  left stick y     boom_up (forward) / boom_down (back)",
            "  right stick y    stick_out (forward) / stick_in (back)",
            "  centred          no_op (once a pushed stick returns; an idle pad changes nothing)",
            f"  one action per decision: the strongest deflection past the dead zone "
            f"({GAMEPAD_DEAD_ZONE:g} by default) wins",
        ]
    )
