"""The teleoperation window: a GLFW window of the library's own, created and driven on one thread.

Why not ``mujoco.viewer``: its window lives on a thread of its own, which the process could not
join before ``glfw.terminate()`` (the process then died with a segmentation fault after writing
the episode), and its shortcuts fire on the action keys (D hid the terrain; W, S, Q, E, A toggle
wireframe, lighting, camera and equality display). Here the calling thread creates the window,
renders into it with ``mujoco.mjr_render`` and destroys it before terminating GLFW; the only
other thread compiles the episode's functions while the window says so, and it is joined before
the window closes. The window binds the keys of ``keys.KEYMAP`` and nothing else; the mouse
moves the camera after the overview (left drag: rotate, right drag: pan, wheel: zoom).

Gamepads are read through GLFW's joystick API before every decision (``read_gamepad``): the
first connected joystick, through its SDL gamepad mapping when GLFW has one (left stick x, y and
right stick y), else its raw axes 0, 1 and 3 (2 when it has three).
"""

from __future__ import annotations

import threading
import time

import jax
import numpy as np

from excavator_jax.apps.teleop import keys as teleop_keys
from excavator_jax.apps.teleop import recorder as teleop_recorder
from excavator_jax.apps.teleop.text import help_text, outcome_text, overlay_text
from excavator_jax.core.errors import InputError
from excavator_jax.core.names import GAMEPAD_DEAD_ZONE, OVERHEAD_SECONDS
from excavator_jax.sim.env import Env
from excavator_jax.sim.scenarios import Scenarios, validate_scenarios

#: Seconds the outcome stays on screen after the episode ends.
OUTCOME_SECONDS = 2.0

#: The window's title (what ``xdotool search --name`` finds); ``: PHASE`` follows it, one of
#: preparing, overview, control, success, collision, timeout.
WINDOW_TITLE = "excavator-jax teleop"

#: Preferred window size in screen coordinates (shrunk to fit the screen).
WINDOW_SIZE = (1200, 800)

_FRAME_S = 1 / 30  # at most this often a re-render for mouse input between decisions
_COUNTDOWN_S = 0.1  # re-render period while a countdown is shown


def read_gamepad(glfw, dead_zone: float) -> tuple[int | None, str | None]:
    """``(action, name)`` of the first connected joystick (``teleop_keys.gamepad_action``);
    ``(None, None)`` when none is connected."""
    for jid in range(glfw.JOYSTICK_1, glfw.JOYSTICK_LAST + 1):
        if not glfw.joystick_present(jid):
            continue
        if glfw.joystick_is_gamepad(jid):
            state = glfw.get_gamepad_state(jid)
            if state is None:
                continue
            axes = list(state.axes)
            lx, ly, ry = axes[glfw.GAMEPAD_AXIS_LEFT_X], axes[glfw.GAMEPAD_AXIS_LEFT_Y], axes[3]
        else:
            values, count = glfw.get_joystick_axes(jid)
            if count < 2:
                continue
            axes = [values[i] for i in range(count)]
            lx, ly = axes[0], axes[1]
            ry = axes[3] if count > 3 else axes[2] if count > 2 else 0.0
        name = glfw.get_joystick_name(jid)
        name = name.decode(errors="replace") if isinstance(name, bytes) else str(name)
        return teleop_keys.gamepad_action(lx, ly, ry, dead_zone), name or f"joystick {jid}"
    return None, None


def _glfw_error(glfw) -> str:
    code, text = glfw.get_error()
    if not code:
        return "no reason given"
    return text.decode(errors="replace") if isinstance(text, bytes) else str(text)


class _Window:
    """A GLFW window showing a MuJoCo model; ``close()`` frees it all and terminates GLFW."""

    def __init__(self, model, data, title: str, on_key):
        self.title = title
        import glfw
        import mujoco

        self.glfw, self.mujoco = glfw, mujoco
        self.model, self.data = model, data
        self._on_key = on_key
        self._reporting = glfw.ERROR_REPORTING
        glfw.ERROR_REPORTING = "ignore"  # failures are raised below as one InputError
        self._window = self._context = None
        self._initialised = False
        self._buttons: set[int] = set()
        self._cursor = (0.0, 0.0)
        self.dirty = True
        self.last_frame = 0.0
        try:
            if not glfw.init():
                raise InputError(f"teleop: cannot open a window: {_glfw_error(glfw)}")
            self._initialised = True
            width, height = WINDOW_SIZE
            monitor = glfw.get_primary_monitor()
            if monitor:
                _, _, area_w, area_h = glfw.get_monitor_workarea(monitor)
                if area_w > 0 and area_h > 0:
                    width, height = min(width, int(0.95 * area_w)), min(height, int(0.9 * area_h))
            glfw.window_hint(glfw.SAMPLES, 4)
            self._window = glfw.create_window(width, height, f"{title}: preparing", None, None)
            if not self._window:
                raise InputError(f"teleop: cannot open a window: {_glfw_error(glfw)}")
            glfw.make_context_current(self._window)
            glfw.swap_interval(1)
            scale = glfw.get_window_content_scale(self._window)[0] or 1.0
            font = int(min(300, max(100, round(150 * scale / 50) * 50)))
            self._context = mujoco.MjrContext(model, mujoco.mjtFontScale(font))
            self.scene = mujoco.MjvScene(model, maxgeom=1000)
            self.option = mujoco.MjvOption()
            self.camera = mujoco.MjvCamera()
            glfw.set_key_callback(self._window, self._key)
            glfw.set_mouse_button_callback(self._window, self._button)
            glfw.set_cursor_pos_callback(self._window, self._move)
            glfw.set_scroll_callback(self._window, self._scroll)
            glfw.set_framebuffer_size_callback(self._window, lambda *_: self._touch())
            glfw.set_window_refresh_callback(self._window, lambda *_: self._touch())
        except BaseException:
            self.close()
            raise

    def _touch(self) -> None:
        self.dirty = True

    def _key(self, window, key, scancode, action, mods) -> None:
        if action == self.glfw.PRESS:
            self._on_key(key)
            self.dirty = True

    def _button(self, window, button, action, mods) -> None:
        # The cursor position comes from the motion events only: asking GLFW here would give
        # the pointer's position now, past motion events still queued.
        if action == self.glfw.PRESS:
            self._buttons.add(button)
        else:
            self._buttons.discard(button)

    def _move(self, window, x, y) -> None:
        dx, dy = x - self._cursor[0], y - self._cursor[1]
        self._cursor = (x, y)
        mouse, glfw = self.mujoco.mjtMouse, self.glfw
        if glfw.MOUSE_BUTTON_LEFT in self._buttons:
            action = mouse.mjMOUSE_ROTATE_V
        elif glfw.MOUSE_BUTTON_RIGHT in self._buttons:
            action = mouse.mjMOUSE_MOVE_V
        elif glfw.MOUSE_BUTTON_MIDDLE in self._buttons:
            action = mouse.mjMOUSE_ZOOM
        else:
            return
        height = max(1, glfw.get_window_size(window)[1])
        self.mujoco.mjv_moveCamera(self.model, action, dx / height, dy / height, self.camera)
        self.dirty = True

    def _scroll(self, window, xoffset, yoffset) -> None:
        zoom = self.mujoco.mjtMouse.mjMOUSE_ZOOM  # wheel up (yoffset > 0): closer
        self.mujoco.mjv_moveCamera(self.model, zoom, 0.0, 0.05 * yoffset, self.camera)
        self.dirty = True

    def phase(self, name: str) -> None:
        """Show ``name`` in the title: ``<title>: <name>``."""
        self.glfw.set_window_title(self._window, f"{self.title}: {name}")

    def overhead(self) -> None:
        """Look through the model's ``overhead`` camera."""
        self.camera.type = self.mujoco.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = self.model.camera("overhead").id
        self.dirty = True

    def free(self) -> None:
        """Switch to the mouse-driven free camera, closer in than MuJoCo's default."""
        self.mujoco.mjv_defaultFreeCamera(self.model, self.camera)
        self.camera.distance *= 0.6
        self.camera.elevation = -35.0
        self.camera.type = self.mujoco.mjtCamera.mjCAMERA_FREE
        self.dirty = True

    def should_close(self) -> bool:
        return bool(self.glfw.window_should_close(self._window))

    def wait(self, seconds: float) -> None:
        """Handle input, waiting for it up to ``seconds`` (none: only what is queued)."""
        if seconds > 1e-4:
            self.glfw.wait_events_timeout(seconds)
        else:
            self.glfw.poll_events()

    def render(self, overlays, banner: str = "") -> None:
        """Draw the scene, each ``(font, gridpos, left, right)`` text overlay, and ``banner`` in
        big letters in the middle of the window."""
        mj = self.mujoco
        width, height = self.glfw.get_framebuffer_size(self._window)
        viewport = mj.MjrRect(0, 0, width, height)
        mj.mjv_updateScene(
            self.model,
            self.data,
            self.option,
            None,
            self.camera,
            mj.mjtCatBit.mjCAT_ALL,
            self.scene,
        )
        mj.mjr_render(viewport, self.scene, self._context)
        for font, grid, left, right in overlays:
            mj.mjr_overlay(font, grid, viewport, left, right, self._context)
        if banner:  # the top of the window's lower 55 %: a little above the middle
            middle = mj.MjrRect(0, 0, width, int(0.55 * height))
            font, grid = mj.mjtFont.mjFONT_BIG, mj.mjtGridPos.mjGRID_TOP
            mj.mjr_overlay(font, grid, middle, banner, "", self._context)
        self.glfw.swap_buffers(self._window)
        self.dirty = False
        self.last_frame = time.perf_counter()

    def close(self) -> None:
        """Free the GL context, destroy the window, terminate GLFW (safe to call twice)."""
        glfw = self.glfw
        if self._context is not None:
            glfw.make_context_current(self._window)
            self._context.free()
            self._context = None
        if self._window is not None:
            glfw.destroy_window(self._window)
            self._window = None
        if self._initialised:
            glfw.terminate()
            self._initialised = False
        glfw.ERROR_REPORTING = self._reporting


class _Session:
    """What the window's callbacks change: the recorder (once compiled) and early-exit flags."""

    def __init__(self):
        self.recorder: teleop_recorder.TeleopRecorder | None = None
        self.pending: list[int] = []  # action keys pressed before the recorder existed
        self.aborted = False
        self.outcome_shown = False  # past the episode's end: keys only close the window
        self.leave = False

    def on_key(self, key: int) -> None:
        action = teleop_keys.key_to_action(key)
        if self.outcome_shown:
            self.leave = self.leave or action == teleop_keys.ABORT
        elif self.recorder is not None:
            self.recorder.press(key)
        elif action == teleop_keys.ABORT:
            self.aborted = True
        elif action is not None:
            self.pending.append(key)

    def stop(self) -> bool:
        return self.aborted or (self.recorder is not None and self.recorder.aborted)


def _status(recorder: teleop_recorder.TeleopRecorder, countdown_s=None, gamepad=None) -> tuple:
    """The top-left overlay: ``overlay_text`` as a ``(font, gridpos, left, right)`` overlay."""
    import mujoco

    return (
        mujoco.mjtFont.mjFONT_NORMAL,
        mujoco.mjtGridPos.mjGRID_TOPLEFT,
        *overlay_text(recorder, countdown_s=countdown_s, gamepad=gamepad),
    )


def _preparing(window: _Window, session: _Session, worker: threading.Thread, result, overlay):
    """Show the overhead view while ``worker`` compiles the episode's functions into ``result``
    (``"recorder"``, or the ``"error"`` raised here); then replay the keys pressed meanwhile.
    Returns the recorder."""
    window.overhead()
    worker.start()
    while worker.is_alive():
        if window.should_close():
            session.aborted = True
        if window.dirty or time.perf_counter() - window.last_frame > 0.5:
            window.render([overlay], "Preparing the simulation...")
        window.wait(0.05)
    worker.join()
    if "error" in result:
        raise result["error"]
    recorder = session.recorder = result["recorder"]
    for key in session.pending:
        recorder.press(key)
    return recorder


def _overview(window: _Window, session: _Session, recorder, overhead_s: float, overlay) -> None:
    """``overhead_s`` seconds of the overhead camera with a countdown (until an abort), then
    the free camera."""
    window.phase("overview")
    control_at = time.perf_counter() + overhead_s
    while not session.stop():
        now = time.perf_counter()
        if window.should_close():
            session.aborted = True
            break
        if now >= control_at:
            break
        if window.dirty or now - window.last_frame >= _COUNTDOWN_S:
            window.render([_status(recorder, control_at - now), overlay])
        window.wait(min(_COUNTDOWN_S, control_at - now))
    window.free()


def _control(window: _Window, session: _Session, recorder, env: Env, mocap_pos, dead_zone, overlay):
    """A decision every ``decision_dt`` seconds of wall time with the held action (the gamepad
    read before each) until the episode ends or is aborted; the scene follows the state (the
    objects' poses from ``mocap_pos``, compiled while preparing). Returns the gamepad's name at
    the last decision (None: none read)."""
    import mujoco

    model, data = window.model, window.data
    window.phase("control")
    dt = env.config.decision_dt
    next_tick = time.perf_counter()
    gamepad = None
    while not (session.stop() or recorder.done):
        if window.should_close():
            session.aborted = True
            break
        now = time.perf_counter()
        if now >= next_tick:
            action, gamepad = read_gamepad(window.glfw, dead_zone)
            recorder.stick(action)
            recorder.tick()
            state = recorder.state
            data.qpos[:] = np.asarray(state.data.qpos)
            data.mocap_pos[:] = np.asarray(mocap_pos(recorder.scenario, env.time_s(state)))
            mujoco.mj_forward(model, data)
            next_tick = max(next_tick + dt, now)
            window.render([_status(recorder, gamepad=gamepad), overlay])
        elif window.dirty and now - window.last_frame >= _FRAME_S:
            window.render([_status(recorder, gamepad=gamepad), overlay])
        window.wait(next_tick - time.perf_counter())
    return gamepad


def _outcome(window: _Window, session: _Session, recorder, gamepad, overlay) -> None:
    """The outcome for ``OUTCOME_SECONDS``, or until Esc or the window is closed."""
    session.outcome_shown = True
    window.phase(recorder.outcome)
    close_at = time.perf_counter() + OUTCOME_SECONDS
    window.dirty = True
    while not (session.leave or window.should_close()):
        now = time.perf_counter()
        if now >= close_at:
            break
        if window.dirty:
            window.render([_status(recorder, gamepad=gamepad), overlay], outcome_text(recorder))
        window.wait(close_at - now)


def run_window(
    env: Env,
    scenario: Scenarios,
    seed: int = 0,
    *,
    overhead_s: float = OVERHEAD_SECONDS,
    dead_zone: float = GAMEPAD_DEAD_ZONE,
    title: str = WINDOW_TITLE,
) -> teleop_recorder.TeleopRecorder | None:
    """Open the window and drive one episode; return its recorder, or None if aborted.

    Phases: preparing (the step compiles on a worker thread; keys are kept), overview
    (``overhead_s`` seconds of the overhead camera with a countdown; keys are held from the
    first decision), control (a decision every ``decision_dt`` seconds of wall time with the
    held action, the gamepad read before each), and the outcome (``OUTCOME_SECONDS``; Esc or
    closing the window ends it early, the episode is kept). Esc, Backspace or closing the
    window before the end aborts. The worker is joined and the window closed on every path.

    Raises:
      InputError: the scenario is invalid, or no window can be opened.
    """
    import mujoco

    validate_scenarios(jax.tree.map(lambda x: np.asarray(x)[None], scenario), "scenario")
    model, data = teleop_recorder.viewer_model_data(env, scenario)
    mocap_pos = teleop_recorder._jitted(env)[2]
    session = _Session()
    result: dict = {}

    def prepare() -> None:
        try:
            recorder = teleop_recorder.TeleopRecorder(env, scenario, seed)
            recorder.warm_up()
            np.asarray(mocap_pos(recorder.scenario, 0.0))
            result["recorder"] = recorder
        except BaseException as err:  # re-raised on the calling thread
            result["error"] = err

    font, grid = mujoco.mjtFont, mujoco.mjtGridPos
    help_overlay = (font.mjFONT_NORMAL, grid.mjGRID_BOTTOMLEFT, *help_text())
    keys_overlay = (font.mjFONT_NORMAL, grid.mjGRID_BOTTOMLEFT, *help_text(compact=True))
    window = _Window(model, data, title, session.on_key)
    worker = threading.Thread(target=prepare, name="teleop-prepare")
    try:
        recorder = _preparing(window, session, worker, result, help_overlay)
        _overview(window, session, recorder, overhead_s, help_overlay)
        gamepad = _control(window, session, recorder, env, mocap_pos, dead_zone, keys_overlay)
        if session.stop():
            return None
        _outcome(window, session, recorder, gamepad, keys_overlay)
        return recorder
    finally:
        if worker.ident is not None:
            worker.join()
        window.close()
