"""``excavator-jax teleop`` in a real window: a virtual X display (Xvfb), keys sent by xdotool.

The command runs as an operator runs it, in a subprocess with ``DISPLAY`` set. The window's
title names its phase (``excavator-jax teleop: overview``, ``: control``, then the outcome), which
is how the test knows when to press keys. It skips only when no X server can be started (Xvfb
missing or failing, said in the skip reason); ``.ci/run`` installs Xvfb, xdotool and
imagemagick with the system package manager.
"""

from __future__ import annotations

import itertools
import os
import select
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.sim.env import NOOP

pytestmark = pytest.mark.slow  # end to end: left out of the fast tier

TITLE = "excavator-jax teleop"


@pytest.fixture(scope="module")
def x_server(tmp_path_factory):
    """A fresh Xvfb server: its process, display name (``:N``, chosen by Xvfb) and log file.

    The server writes its messages to a file, not a pipe that nobody reads once it runs (a full
    pipe would block the server). ``-noreset`` keeps it from resetting each time its last
    client closes: the module's tests open the display one after another.
    """
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("no X server can be started: Xvfb is not installed (.ci/run installs it)")
    for tool, package in (("xdotool", "xdotool"), ("import", "imagemagick")):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is missing: install {package} (.ci/run does)")
    log = tmp_path_factory.mktemp("xvfb") / "xvfb.log"
    read_fd, write_fd = os.pipe()
    with open(log, "wb") as log_file:
        server = subprocess.Popen(
            [exe, "-displayfd", str(write_fd), "-screen", "0", "1280x1024x24"]
            + ["-nolisten", "tcp", "-noreset"],
            pass_fds=(write_fd,),
            stdout=subprocess.DEVNULL,
            stderr=log_file,
        )
    os.close(write_fd)
    number = b""
    deadline = time.monotonic() + 20
    while not number.endswith(b"\n") and time.monotonic() < deadline:
        ready, _, _ = select.select([read_fd], [], [], 0.5)
        if ready:
            chunk = os.read(read_fd, 16)
            if not chunk:
                break
            number += chunk
    os.close(read_fd)
    if not number.strip().isdigit():
        server.kill()
        server.wait(timeout=10)
        reason = _tail(log) or "no display number"
        pytest.skip(f"no X server can be started: Xvfb failed ({reason})")
    yield server, f":{number.decode().strip()}", log
    server.terminate()
    server.wait(timeout=10)


def _tail(log) -> str:
    lines = log.read_text(errors="replace").strip().splitlines()
    return lines[-1] if lines else ""


@pytest.fixture
def display(x_server):
    """The server's display name, once a client can open it (checked before each test)."""
    server, name, log = x_server
    deadline = time.monotonic() + 20
    while True:
        if server.poll() is not None:
            pytest.fail(f"Xvfb on {name} exited with {server.returncode}: {_tail(log)}")
        probe = subprocess.run(
            ["xdotool", "getdisplaygeometry"], env=_env(name), capture_output=True, text=True
        )
        if probe.returncode == 0:
            return name
        if time.monotonic() > deadline:
            pytest.fail(f"Xvfb on {name} runs but no client can open it: {probe.stderr.strip()}")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("window") / "s.npz")
    ex.save_scenarios(path, ex.sample_scenarios(2, seed=5))
    return path


def _env(display: str) -> dict:
    env = dict(os.environ, DISPLAY=display, EXCAVATOR_JAX_CPU_DEVICES="1")
    env.pop("WAYLAND_DISPLAY", None)
    return env


def _start(display, scenario_file, out, overview):
    script = os.path.join(os.path.dirname(sys.executable), "excavator-jax")
    cmd = [script] if os.path.exists(script) else [sys.executable, "-m", "excavator_jax.apps.cli"]
    cmd += ["teleop", "--scenarios", scenario_file, "--index", "0", "--out", out]
    cmd += ["--overview", str(overview)]
    return subprocess.Popen(
        cmd, env=_env(display), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _x(display, *args, timeout=10) -> str:
    """Run an X tool (xdotool, import) on ``display``; its stdout."""
    done = subprocess.run(
        list(args), env=_env(display), capture_output=True, text=True, timeout=timeout
    )
    if done.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed: {done.stderr.strip()}")
    return done.stdout


def _died(proc) -> str:
    out, err = proc.communicate(timeout=10)
    return f"teleop exited with {proc.returncode} before the window got there:\n{out}\n{err}"


def _window(display, proc, timeout=90.0) -> str:
    """The id of the teleop window, once it is mapped."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(_died(proc))
        found = subprocess.run(
            ["xdotool", "search", "--onlyvisible", "--name", f"^{TITLE}"],
            env=_env(display),
            capture_output=True,
            text=True,
            timeout=10,
        )
        if found.stdout.split():
            return found.stdout.split()[0]
        time.sleep(0.2)
    proc.kill()
    pytest.fail(f"no window named {TITLE!r} within {timeout:.0f} s")


def _wait_phase(display, proc, window, phases, timeout=60.0) -> str:
    """Wait until the window's title ends in one of ``phases``; return the title."""
    deadline = time.monotonic() + timeout
    title = ""
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(_died(proc) + f"\n(last title {title!r}, waiting for {phases})")
        title = _x(display, "xdotool", "getwindowname", window).strip()
        if title.split(": ")[-1] in phases:
            return title
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"the window's title stayed {title!r}, expected one of {phases}")


def _key(display, window, key) -> None:
    _x(display, "xdotool", "windowfocus", window)
    _x(display, "xdotool", "key", key)


def _terrain_fraction(png: str) -> float:
    """Fraction of the screenshot's pixels in the regolith's lit greys (neutral, 70..200)."""
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB")).astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    grey = (abs(r - g) <= 12) & (abs(g - b) <= 12) & (r >= 70) & (r <= 200)
    return float(grey.mean())


def test_keys_in_the_window_are_recorded_and_the_exit_is_clean(display, scenario_file, tmp_path):
    out = str(tmp_path / "d.npz")
    shot = str(tmp_path / "window.png")
    proc = _start(display, scenario_file, out, overview=2)
    try:
        window = _window(display, proc)
        _wait_phase(display, proc, window, ("overview",))
        _key(display, window, "Left")  # during the overview: held from the first decision
        _wait_phase(display, proc, window, ("control",))
        time.sleep(0.8)
        _key(display, window, "w")  # boom up (W toggled wireframe in MuJoCo's viewer)
        time.sleep(0.8)
        _key(display, window, "d")  # swing right (D hid the terrain in MuJoCo's viewer)
        time.sleep(0.5)
        _x(display, "import", "-window", window, shot)
        _key(display, window, "space")
        # At most 150 decisions; the loop draws a frame at each, so with the other worker's
        # compilations on the same cores the software renderer sets the pace, not 10 Hz (one
        # run of the suite on 2026-12-20 was still in control after 40 s).
        title = _wait_phase(display, proc, window, ("success", "collision", "timeout"), 120)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, f"exit status {proc.returncode}\n{stdout}\n{stderr}"
    assert "Traceback" not in stderr
    assert f"wrote episode 0 ({title.split(': ')[-1]}," in stdout
    fraction = _terrain_fraction(shot)
    assert fraction > 0.15, f"terrain pixels cover {fraction:.1%} of the window after D"

    d = ex.load_demos(out)
    n = int(d.lengths[0])
    actions, masks = d.actions[0, :n], d.masks[0, :n]
    first = 4 if masks[0, 4] else NOOP  # swing left, unless masked at the start
    assert actions[0] == first, f"the overview's key was not held from decision 0: {actions[:5]}"
    held = [int(a) for a, _ in itertools.groupby(a for a in actions if a != NOOP)]
    assert held == [4, 0, 5], f"held actions {held}, keys sent: Left, W, D, Space"
    assert actions[-1] == NOOP  # Space released the last key
    assert d.meta["demonstrator"] == "human"


def test_escape_during_the_overview_aborts_and_exits_cleanly(display, scenario_file, tmp_path):
    out = str(tmp_path / "d.npz")
    proc = _start(display, scenario_file, out, overview=60)
    try:
        window = _window(display, proc)
        _wait_phase(display, proc, window, ("overview",))
        _key(display, window, "Escape")
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, f"exit status {proc.returncode}\n{stdout}\n{stderr}"
    assert stdout.strip() == f"teleop: aborted before the episode ended; nothing written to {out}"
    assert not os.path.exists(out)
