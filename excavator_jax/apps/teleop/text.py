"""What the teleoperation window writes: the status overlay, the outcome banner and the help.

Plain text from the recorder's state, so that tests read what an operator would see without a
window (``window`` renders it with MuJoCo's overlay fonts).
"""

from __future__ import annotations

import numpy as np

from excavator_jax.apps.teleop import keys as teleop_keys
from excavator_jax.apps.teleop import recorder as teleop_recorder
from excavator_jax.sim import collision
from excavator_jax.sim.env import ACTIONS
from excavator_jax.sim.scene import JOINTS

__all__ = ["help_text", "outcome_text", "overlay_text"]


def _action_name(action: int) -> str:
    return "no-op" if ACTIONS[action] == "no_op" else ACTIONS[action].replace("_", " ")


def overlay_text(
    recorder: teleop_recorder.TeleopRecorder,
    *,
    countdown_s: float | None = None,
    gamepad: str | None = None,
) -> tuple[str, str]:
    """What the window shows over the scene, as ``(labels, values)`` of a two-column table.

    Rows: the seconds until control starts (``countdown_s``, during the overview), the held
    action and what set it, the decision count, the time left, the nearest obstacle (rock or
    rover) and the arm's clearance from every collider, on the hydraulic machine its payload
    and the joints' speeds (the lag and the swing's inertia made visible), a note when the last decision's held
    action was masked, and the gamepad in use (``gamepad``, its name).
    """
    env = recorder.env
    horizon = env.config.max_decisions
    rows = []
    if countdown_s is not None:
        rows.append(
            ("Control starts in", f"{max(0.0, countdown_s):.1f} s (keys pressed now are held)")
        )
    held = recorder.held
    if held is None:
        rows.append(("Held action", "none (no-op)"))
    else:
        source = (
            teleop_keys.key_labels(held) if recorder.held_by == "keyboard" else recorder.held_by
        )
        rows.append(("Held action", f"{_action_name(held)}  [{source}]"))
    n = recorder.decisions
    rows.append(("Decision", f"{n} / {horizon}"))
    rows.append(("Time left", f"{(horizon - n) * env.config.decision_dt:.1f} s"))
    clear = recorder.clearances()
    nearest = int(np.argmin(clear[:2]))  # the obstacles: rock, rover
    rows.append(("Nearest obstacle", f"{collision.COLLIDERS[nearest]} {clear[nearest]:.2f} m"))
    listed = "  ".join(f"{c} {v:.2f}" for c, v in zip(collision.COLLIDERS, clear, strict=True))
    rows.append(("Clearances", listed + " m"))
    if env.hydraulic:  # what the operator feels: the load, and how fast the arm moves now
        speeds = "  ".join(
            f"{j} {v if abs(v) >= 0.005 else 0.0:+.2f}"  # no "-0.00" at rest
            for j, v in zip(JOINTS, np.asarray(recorder.state.data.qvel), strict=True)
        )
        rows.append(("Machine", f"hydraulic, payload {float(recorder.scenario.payload_kg):.0f} kg"))
        rows.append(("Joint speeds", speeds + " rad/s"))
    if recorder.fallbacks and recorder.fallbacks[-1] == n - 1 and held is not None:
        rows.append(("Masked", f"{_action_name(held)} is not allowed here: no-op taken"))
    if gamepad:
        rows.append(("Gamepad", gamepad))
    return "\n".join(r[0] for r in rows), "\n".join(r[1] for r in rows)


def outcome_text(recorder: teleop_recorder.TeleopRecorder) -> str:
    """The end-of-episode banner: success, collision (with what) or timeout; "" while running."""
    outcome = recorder.outcome
    if outcome is None:
        return ""
    if outcome == "collision":
        return "COLLISION with " + " and ".join(recorder.collided_with or ["an object"])
    if outcome == "success":
        return "SUCCESS: the bucket reached the dump area"
    return f"TIMEOUT after {recorder.decisions} decisions"


def help_text(compact: bool = False) -> tuple[str, str]:
    """The key, gamepad and mouse bindings as ``(inputs, meanings)`` columns (from ``KEYMAP``);
    ``compact``: the keys in one row (shown during control, to keep the scene in view)."""
    label = teleop_keys.key_labels
    noop = ACTIONS.index("no_op")
    if compact:

        def pair(a: int, b: int) -> str:  # "W/S Up/Down" from "W / Up" and "S / Down"
            both = zip(label(a).split(" / "), label(b).split(" / "), strict=False)
            return " ".join(f"{x}/{y}" for x, y in both)

        keys = (
            f"{pair(0, 1)}: boom   {pair(2, 3)}: stick   {pair(4, 5)}: swing   "
            f"{label(noop)}: no-op   {label(teleop_keys.ABORT).replace(' ', '')}: abort"
        )
        return "Keys", keys
    rows = [
        (f"{label(0)}, {label(1)}", "boom up, down"),
        (f"{label(2)}, {label(3)}", "stick in, out"),
        (f"{label(4)}, {label(5)}", "swing left, right"),
        (label(noop), "no-op"),
        (label(teleop_keys.ABORT), "abort (nothing is written)"),
        ("gamepad", "left stick: swing, boom; right stick: stick"),
        ("mouse", "after the overview: drag to rotate, right drag to pan, wheel to zoom"),
    ]
    return "\n".join(r[0] for r in rows), "\n".join(r[1] for r in rows)
