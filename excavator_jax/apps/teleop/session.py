"""Human teleoperation: drive the excavator from the keyboard or a gamepad and record the episode.

The operator first sees the scene from overhead for ``OVERHEAD_SECONDS`` (the paper's five
seconds of overview), then controls the arm with the keys in ``KEYMAP`` or a gamepad's sticks
(``gamepad_action``), one decision of ``decision_dt`` seconds of wall time at a time, until the
episode ends (success, collision or timeout). The episode is recorded exactly as a policy's, so a
human demonstration is interchangeable with a policy's in ``demos``.

:func:`run_viewer` is the whole session; three modules beside it do the work: ``keys`` (the key
and gamepad bindings, without JAX), ``recorder`` (everything headless: ``TeleopRecorder``,
``run_scripted``, ``save_episode``) and ``window`` (the library's own GLFW window on the main
thread, so no viewer shortcut can fire on an action key and nothing is left running when it
closes).
"""

from __future__ import annotations

import math

from excavator_jax.apps.teleop import window as teleop_window
from excavator_jax.apps.teleop.keys import gamepad_action
from excavator_jax.apps.teleop.recorder import has_display
from excavator_jax.core.errors import InputError
from excavator_jax.core.names import GAMEPAD_DEAD_ZONE, OVERHEAD_SECONDS
from excavator_jax.runs import demos as demos_lib
from excavator_jax.sim.env import Env
from excavator_jax.sim.scenarios import Scenarios

__all__ = ["run_viewer"]


def run_viewer(
    env: Env,
    scenario: Scenarios,
    seed: int = 0,
    *,
    overhead_s: float = OVERHEAD_SECONDS,
    dead_zone: float = GAMEPAD_DEAD_ZONE,
    meta: dict | None = None,
    operator: str | None = None,
) -> demos_lib.Demos | None:
    """Teleoperate one episode in the library's window; return its ``Demos``, or None if aborted.

    Shows ``overhead_s`` seconds of the model's ``overhead`` camera, then switches to the free
    camera and takes one decision per ``decision_dt`` seconds of wall time with the held action
    until the episode ends, then shows the outcome for ``teleop_window.OUTCOME_SECONDS``.
    Closing the window or an abort key before the end records nothing. The window is closed
    and GLFW terminated before this returns, on every path.

    Raises:
      InputError: no display is available or no window can be opened there; ``overhead_s`` is
        negative; ``dead_zone`` is not in [0, 1).
    """
    if not has_display():
        raise InputError(
            "teleop: no display found (set DISPLAY, or run on a machine with a screen)"
        )
    if not (math.isfinite(overhead_s) and overhead_s >= 0):
        raise InputError(f"overview: expected a non-negative number of seconds, got {overhead_s!r}")
    gamepad_action(0.0, 0.0, 0.0, dead_zone)  # checks the dead zone
    recorder = teleop_window.run_window(
        env, scenario, seed, overhead_s=overhead_s, dead_zone=dead_zone
    )
    if recorder is None or not recorder.done:
        return None
    return recorder.to_demos(meta, operator)
