"""Human teleoperation: drive the excavator from the keyboard and record the episode as demos.

The operator first sees the scene from overhead for ``OVERHEAD_SECONDS`` (the paper's five
seconds of overview), then controls the arm with the keys in ``KEYMAP``, one decision of
``decision_dt`` seconds of wall time at a time, until the episode ends (success, collision or
timeout). The episode is recorded exactly as ``rollout.Trajectory`` records a policy's: joint
angles, observation and action mask *before* each decision, then the action taken, so a human
demonstration is interchangeable with a policy's in ``demos``.

The viewer only reports key presses, not releases, so an action key is latched: it stays held
until another action key or Space (no-op) replaces it. A held action the mask forbids is
replaced by no-op for that decision (counted in ``TeleopRecorder.fallbacks``) and stays held.

Everything except the window is headless and testable: ``TeleopRecorder`` is the state machine
the viewer's key callback drives, and ``run_scripted`` replays a key log through it.
"""

from __future__ import annotations

import copy
import os
import sys
import time
from collections.abc import Sequence

import jax
import numpy as np

from excavator_jax import demos as demos_lib
from excavator_jax import terrain
from excavator_jax.env import ACTIONS, NOOP, Env, State
from excavator_jax.scenarios import Scenarios, validate_scenarios

#: Seconds of overhead view before the operator takes control (the paper's five seconds).
OVERHEAD_SECONDS = 5.0

#: Pseudo-action of the abort keys: stop without recording anything.
ABORT = -1

#: GLFW key codes (what ``mujoco.viewer.launch_passive`` passes to ``key_callback``).
_KEY_RIGHT, _KEY_LEFT, _KEY_DOWN, _KEY_UP = 262, 263, 264, 265
_KEY_SPACE, _KEY_ESCAPE, _KEY_BACKSPACE = 32, 256, 259

#: Key bindings: GLFW key code -> (key label, action index in ``ACTIONS``, or ``ABORT``).
#: Letters are their uppercase ASCII codes. Note that MuJoCo's viewer keeps its own shortcuts
#: too (most letters toggle a rendering flag, e.g. W wireframe); the arrow keys have none that
#: matter while the viewer is driven from Python.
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


def keys_help() -> str:
    """One line per action listing its keys, built from ``KEYMAP`` (for ``--help``)."""
    names = list(ACTIONS) + ["abort (nothing is written)"]
    lines = []
    for index, name in enumerate(names):
        action = ABORT if index == len(ACTIONS) else index
        keys = [label for label, a in KEYMAP.values() if a == action]
        lines.append(f"  {' / '.join(keys):<16} {name}")
    return "\n".join(lines)


def has_display() -> bool:
    """Whether a window can be opened: on Linux, ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


_JITTED: dict = {}


def _jitted(env: Env):
    """``(reset, step, mocap_pos)`` jitted once per environment."""
    key = id(env)
    if key not in _JITTED:
        _JITTED[key] = (
            env,
            jax.jit(env.reset),
            jax.jit(env.step),
            jax.jit(env._mocap_pos),  # the poses reset and step give MJX
        )
    return _JITTED[key][1:]


class TeleopRecorder:
    """Headless teleoperation state machine over one episode.

    ``press(keycode)`` (the viewer's key callback) changes the held action or aborts; ``tick()``
    takes one decision with the held action and records it. Key presses may come from another
    thread: ``press`` only assigns attributes.

    Attributes:
      env: the environment.
      scenario: the episode's scenario (a single one, numpy).
      seed: stored in the metadata (the environment itself is deterministic).
      state: the current ``env.State``.
      held: the latched action index, or None before any action key.
      aborted: an abort key was pressed.
      fallbacks: decision indices at which the held action was masked and no-op was taken.
    """

    def __init__(self, env: Env, scenario: Scenarios, seed: int = 0):
        batch = validate_scenarios(
            jax.tree.map(lambda x: np.asarray(x)[None], scenario), "scenario"
        )
        self.env = env
        self.scenario = batch[0]
        self.seed = int(seed)
        self._reset, self._step, _ = _jitted(env)
        self.state: State = self._reset(self.scenario)
        self.held: int | None = None
        self.aborted = False
        self.fallbacks: list[int] = []
        self._qpos: list[np.ndarray] = []
        self._obs: list[np.ndarray] = []
        self._mask: list[np.ndarray] = []
        self._actions: list[int] = []

    @property
    def done(self) -> bool:
        """The episode is over (success, collision or timeout)."""
        return bool(self.state.done)

    @property
    def finished(self) -> bool:
        """Nothing more to record: the episode is over or was aborted."""
        return self.aborted or self.done

    @property
    def decisions(self) -> int:
        """Decisions taken so far."""
        return len(self._actions)

    def press(self, keycode: int) -> None:
        """Handle a key press: latch its action, abort, or ignore an unbound key."""
        action = key_to_action(keycode)
        if action == ABORT:
            self.aborted = True
        elif action is not None:
            self.held = action

    def tick(self) -> int | None:
        """Take one decision with the held action; return the action taken (None if finished)."""
        if self.finished:
            return None
        state = self.state
        mask = np.asarray(state.mask)
        action = NOOP if self.held is None else self.held
        if not mask[action]:
            self.fallbacks.append(self.decisions)
            action = NOOP
        self._qpos.append(np.asarray(state.data.qpos, np.float32))
        self._obs.append(np.asarray(state.obs, np.float32))
        self._mask.append(mask.astype(bool))
        self._actions.append(action)
        self.state = self._step(state, np.int32(action))
        return action

    def to_demos(self, meta: dict | None = None, operator: str | None = None) -> demos_lib.Demos:
        """The recorded episode as a one-episode ``Demos``, padded to ``max_decisions``.

        Padding repeats the final (frozen) state's joint angles, observation and mask with
        action 6, as a policy's rollout does.

        Raises:
          ValueError: no decision was taken yet.
        """
        n = self.decisions
        if n == 0:
            raise ValueError("teleop: no decision was recorded")
        horizon = self.env.config.max_decisions
        final = self.state
        pad = horizon - n

        def padded(rows: list[np.ndarray], last: np.ndarray) -> np.ndarray:
            return np.stack(rows + [last] * pad)[None]

        info = {
            "demonstrator": "human",
            "seed": self.seed,
            "format_version": demos_lib.FORMAT_VERSION,
            "masked_fallbacks": len(self.fallbacks),
        }
        if operator:
            info["operator"] = operator
        info.update(meta or {})
        recorded = demos_lib.Demos(
            scenarios=jax.tree.map(lambda x: np.asarray(x)[None], self.scenario),
            qpos=padded(self._qpos, np.asarray(final.data.qpos, np.float32)),
            obs=padded(self._obs, np.asarray(final.obs, np.float32)),
            actions=np.asarray([self._actions + [NOOP] * pad], np.int32),
            masks=padded(self._mask, np.asarray(final.mask, bool)),
            lengths=np.asarray([n], np.int32),
            success=np.asarray([bool(final.success)]),
            collided=np.asarray([bool(final.collided)]),
            path_length=np.asarray([float(final.path_length)], np.float32),
            styles=np.asarray([-1], np.int32),
            meta=info,
        )
        return demos_lib.validate_demos(recorded, "teleop demos")


def run_scripted(
    env: Env,
    scenario: Scenarios,
    keys: Sequence[int | None],
    seed: int = 0,
    meta: dict | None = None,
    operator: str | None = None,
) -> demos_lib.Demos:
    """Replay a key log: ``keys[i]`` is pressed before decision ``i`` (None: no key, the held
    action carries on). Stops early when the episode ends or an abort key comes.

    Raises:
      ValueError: the log aborted the episode, or took no decision.
    """
    recorder = TeleopRecorder(env, scenario, seed)
    for key in keys:
        if key is not None:
            recorder.press(key)
        if recorder.finished:
            break
        recorder.tick()
    if recorder.aborted:
        raise ValueError("teleop: the key log aborts the episode")
    return recorder.to_demos(meta, operator)


def save_episode(path: str, episode: demos_lib.Demos, append: bool = False) -> demos_lib.Demos:
    """Write ``episode`` to ``path`` atomically; with ``append``, after the episodes already there.

    Returns the demos written. Nothing a user gave is lost: an existing file is only ever
    extended, and only when ``append`` is set.

    Raises:
      ValueError: ``path`` exists and ``append`` is False; the existing file is not a valid
        demonstration set or has another episode length.
    """
    if os.path.exists(path):
        if not append:
            raise ValueError(f"--out: {path} exists (pass --append to add the episode to it)")
        old = demos_lib.load_demos(path)
        if old.actions.shape[1] != episode.actions.shape[1]:
            raise ValueError(
                f"--append: {path} has {old.actions.shape[1]} decisions per episode, "
                f"expected {episode.actions.shape[1]}"
            )
        episode = demos_lib.concat_demos(old, episode)
    demos_lib.save_demos(path, episode)
    return episode


def viewer_model_data(env: Env, scenario: Scenarios):
    """A host ``(MjModel, MjData)`` pair showing ``scenario`` at time 0.

    The model is a copy of the environment's (the rock's radius and the terrain are written
    into it): mocap poses of the truck, rock and rover, the rock's size, the terrain hfield.
    """
    import mujoco

    model = copy.deepcopy(env.mj_model)
    rock = model.geom("rock").id
    model.geom_size[rock, 0] = float(scenario.rock_radius)
    hf = model.hfield("terrain").id
    adr, rows, cols = model.hfield_adr[hf], model.hfield_nrow[hf], model.hfield_ncol[hf]
    heights = np.asarray(env.terrain_heights(jax.tree.map(np.asarray, scenario)))
    if heights.shape != (rows, cols):
        raise ValueError(
            f"teleop: terrain {heights.shape} does not match the hfield ({rows}, {cols})"
        )
    model.hfield_data[adr : adr + rows * cols] = terrain.to_hfield_data(heights)
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(scenario.start_qpos)
    data.mocap_pos[:] = np.asarray(env._mocap_pos(scenario, 0.0))
    data.mocap_quat[:] = np.asarray(env._mocap_quat(scenario))
    mujoco.mj_forward(model, data)
    return model, data


def run_viewer(
    env: Env,
    scenario: Scenarios,
    seed: int = 0,
    *,
    overhead_s: float = OVERHEAD_SECONDS,
    meta: dict | None = None,
    operator: str | None = None,
) -> demos_lib.Demos | None:
    """Teleoperate one episode in MuJoCo's viewer; return its ``Demos``, or None if aborted.

    Shows ``overhead_s`` seconds of the model's ``overhead`` camera, then switches to the free
    camera and takes one decision per ``decision_dt`` seconds of wall time with the held key
    until the episode ends. Closing the window or an abort key before the end records nothing.

    Raises:
      ValueError: no display is available.
    """
    if not has_display():
        raise ValueError(
            "teleop: no display found (set DISPLAY, or run on a machine with a screen)"
        )
    import mujoco
    import mujoco.viewer

    recorder = TeleopRecorder(env, scenario, seed)
    _, _, mocap_pos = _jitted(env)
    model, data = viewer_model_data(env, recorder.scenario)
    dt = env.config.decision_dt
    with mujoco.viewer.launch_passive(model, data, key_callback=recorder.press) as viewer:
        viewer.update_hfield(model.hfield("terrain").id)
        with viewer.lock():
            viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            viewer.cam.fixedcamid = model.camera("overhead").id
        viewer.sync()
        end = time.perf_counter() + overhead_s
        while viewer.is_running() and not recorder.aborted and time.perf_counter() < end:
            time.sleep(0.02)
        with viewer.lock():
            mujoco.mjv_defaultFreeCamera(model, viewer.cam)
            viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        next_tick = time.perf_counter()
        while viewer.is_running() and not recorder.finished:
            recorder.tick()
            state = recorder.state
            with viewer.lock():
                data.qpos[:] = np.asarray(state.data.qpos)
                data.mocap_pos[:] = np.asarray(mocap_pos(recorder.scenario, env.time_s(state)))
                mujoco.mj_forward(model, data)
            viewer.sync()
            next_tick += dt
            time.sleep(max(0.0, next_tick - time.perf_counter()))
    if not recorder.done:
        return None
    return recorder.to_demos(meta, operator)


__all__ = [
    "ABORT",
    "KEYMAP",
    "OVERHEAD_SECONDS",
    "TeleopRecorder",
    "has_display",
    "key_to_action",
    "keys_help",
    "run_scripted",
    "run_viewer",
    "save_episode",
    "viewer_model_data",
]
