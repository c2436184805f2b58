"""Teleoperation without a window: the recorder, replays and files.

This module holds everything that runs headless, so that the window (``window``, driven by
``session.run_viewer``) builds on it and tests drive it. The key and gamepad bindings live in
``keys`` (importable without JAX, for ``--help``).

Human teleoperation: drive the excavator from the keyboard or a gamepad and record the episode.

The operator first sees the scene from overhead for ``OVERHEAD_SECONDS`` (the paper's five
seconds of overview), then controls the arm with the keys in ``KEYMAP`` or a gamepad's sticks
(``gamepad_action``), one decision of ``decision_dt`` seconds of wall time at a time, until the
episode ends (success, collision or timeout). The episode is recorded exactly as
``pool.Trajectory`` records a policy's: joint angles, observation and action mask *before*
each decision, then the action taken, so a human demonstration is interchangeable with a
policy's in ``demos``.

An action key is latched: it stays held until another action key or Space (no-op) replaces it;
keys pressed during the overview are held from the first decision. A gamepad stick pushed past
the dead zone holds its action the same way, and letting it return to the centre holds no-op;
whichever input changed last wins. A held action the mask forbids is replaced by no-op for that
decision (counted in ``TeleopRecorder.fallbacks``) and stays held.

The window is the library's own (``teleop_window``): a GLFW window on the main thread, so no
viewer shortcut can fire on an action key and nothing is left running when it closes. Everything
else is headless and testable: ``TeleopRecorder`` is the state machine the window's callbacks
drive, and ``run_scripted`` replays a key log through it.
"""

from __future__ import annotations

import copy
import functools
import os
import sys
from collections.abc import Sequence

import jax
import numpy as np

from excavator_jax.apps.teleop.keys import (
    ABORT,
    key_to_action,
)
from excavator_jax.core.errors import InputError
from excavator_jax.runs import demos as demos_lib
from excavator_jax.sim import collision, terrain
from excavator_jax.sim.env import ACTIONS, NOOP, Env, State
from excavator_jax.sim.scenarios import Scenarios, validate_scenarios


def has_display() -> bool:
    """Whether a window can be opened: on Linux, ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@functools.lru_cache(maxsize=2)
def _jitted(env: Env):
    """``(reset, step, mocap_pos, clearances)`` jitted once per environment."""
    return (
        jax.jit(env.reset),
        jax.jit(env.step),
        jax.jit(env._mocap_pos),  # the drawn scene's object poses
        jax.jit(env.clearances),
    )


class TeleopRecorder:
    """Headless teleoperation state machine over one episode.

    ``press(keycode)`` (the window's key callback) changes the held action or aborts,
    ``stick(action)`` does the same for the gamepad; ``tick()`` takes one decision with the held
    action and records it. ``press`` and ``stick`` only assign attributes.

    Attributes:
      env: the environment.
      scenario: the episode's scenario (a single one, numpy).
      seed: stored in the metadata (the environment itself is deterministic).
      state: the current ``env.State``.
      held: the latched action index, or None before any action key or stick deflection.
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
        self._reset, self._step, _, self._clearances = _jitted(env)
        self.state: State = self._reset(self.scenario)
        self.held: int | None = None
        self.aborted = False
        self.fallbacks: list[int] = []
        self.held_by: str | None = None  # "keyboard" or "gamepad": what set ``held``
        self._stick: int | None = None
        self._clear: tuple[int, np.ndarray] | None = None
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

    @property
    def outcome(self) -> str | None:
        """``"success"``, ``"collision"`` or ``"timeout"`` once the episode is over, else None."""
        state = self.state
        if not bool(state.done):
            return None
        return (
            "success" if bool(state.success) else "collision" if bool(state.collided) else "timeout"
        )

    @property
    def collided_with(self) -> list[str]:
        """The colliders (``collision.COLLIDERS``) the arm hit."""
        hit = np.asarray(self.state.collided_with)
        return [name for name, h in zip(collision.COLLIDERS, hit, strict=True) if h]

    def press(self, keycode: int) -> None:
        """Handle a key press: latch its action, abort, or ignore an unbound key."""
        action = key_to_action(keycode)
        if action == ABORT:
            self.aborted = True
        elif action is not None:
            self.held = action
            self.held_by = "keyboard"

    def stick(self, action: int | None) -> None:
        """Handle the gamepad's action (``gamepad_action``) sampled before a decision.

        A change latches the new action, and a return to the centre (None) latches no-op; a stick
        held where it was changes nothing, so a key pressed meanwhile stays held.
        """
        if action is not None and not 0 <= action < len(ACTIONS):
            raise InputError(
                f"gamepad action: expected None or 0..{len(ACTIONS) - 1}, got {action!r}"
            )
        if action != self._stick:
            self._stick = action
            self.held = NOOP if action is None else action
            self.held_by = "gamepad"

    def clearances(self) -> np.ndarray:
        """``(4,)`` clearances (metres) of the arm from ``collision.COLLIDERS`` now."""
        if self._clear is None or self._clear[0] != self.decisions:
            state = self.state
            values = self._clearances(
                state.data.qpos,
                state.scenario,
                state.heights,
                self.env.time_s(state),
                state.flatness,
            )
            self._clear = (self.decisions, np.asarray(values, np.float64))
        return self._clear[1]

    def warm_up(self) -> None:
        """Compile the step and the clearances now (not at the first decision); records nothing."""
        jax.block_until_ready(self._step(self.state, np.int32(NOOP)))
        self.clearances()

    def tick(self) -> int | None:
        """Take one decision with the held action; return the action taken (None if finished)."""
        if self.finished:
            return None
        state = self.state
        mask = np.asarray(state.allowed)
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
        action NOOP, as a policy's rollout does.

        Raises:
          InputError: no decision was taken yet.
        """
        n = self.decisions
        if n == 0:
            raise InputError("teleop: no decision was recorded")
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
            masks=padded(self._mask, np.asarray(final.allowed, bool)),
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
      InputError: the log aborted the episode, or took no decision.
    """
    recorder = TeleopRecorder(env, scenario, seed)
    for key in keys:
        if key is not None:
            recorder.press(key)
        if recorder.finished:
            break
        recorder.tick()
    if recorder.aborted:
        raise InputError("teleop: the key log aborts the episode")
    return recorder.to_demos(meta, operator)


def save_episode(path: str, episode: demos_lib.Demos, append: bool = False) -> demos_lib.Demos:
    """Write ``episode`` to ``path`` atomically; with ``append``, after the episodes already there.

    Returns the demos written. Nothing a user gave is lost: an existing file is only ever
    extended, and only when ``append`` is set.

    Raises:
      InputError: ``path`` exists and ``append`` is False; the existing file is not a valid
        demonstration set or has another episode length.
    """
    if os.path.exists(path):
        if not append:
            raise InputError(f"--out: {path} exists (pass --append to add the episode to it)")
        old = demos_lib.load_demos(path)
        if old.actions.shape[1] != episode.actions.shape[1]:
            raise InputError(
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
        raise InputError(
            f"teleop: terrain {heights.shape} does not match the hfield ({rows}, {cols})"
        )
    model.hfield_data[adr : adr + rows * cols] = terrain.to_hfield_data(heights)
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(scenario.start_qpos)
    data.mocap_pos[:] = np.asarray(env._mocap_pos(scenario, 0.0))
    data.mocap_quat[:] = np.asarray(env._mocap_quat(scenario))
    mujoco.mj_forward(model, data)
    return model, data


__all__ = [
    "TeleopRecorder",
    "has_display",
    "run_scripted",
    "save_episode",
    "viewer_model_data",
]
