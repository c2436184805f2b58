"""Teleoperation headless: key and gamepad bindings, scripted episodes, the overlay, the append
path, the CLI's checks. The window itself is tested in test_teleop_window.py."""

import os
import sys

import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax.apps import cli
from excavator_jax.apps.teleop import keys, recorder, session
from excavator_jax.apps.teleop import text as teleop_text
from excavator_jax.core import names
from excavator_jax.runs import demos
from excavator_jax.sim import collision, terrain
from excavator_jax.sim.env import ACTIONS, NOOP

# Documented bindings (GLFW codes) -> action; the arrows are 262 right, 263 left, 264 down, 265 up.
DOCUMENTED = {
    ord("W"): 0,
    265: 0,
    ord("S"): 1,
    264: 1,
    ord("Q"): 2,
    ord("E"): 3,
    ord("A"): 4,
    263: 4,
    ord("D"): 5,
    262: 5,
    32: NOOP,
    256: keys.ABORT,
    259: keys.ABORT,
}


@pytest.fixture(scope="module")
def scenario():
    return ex.sample_scenarios(2, seed=5)[0]


def test_key_to_action_documented_and_unknown():
    assert set(keys.KEYMAP) == set(DOCUMENTED)
    for key, action in DOCUMENTED.items():
        assert keys.key_to_action(key) == action
    assert keys.key_to_action(ord("Z")) is None
    assert keys.key_to_action(ord("w")) is None  # GLFW sends uppercase codes only
    assert keys.key_to_action(None) is None
    # Every action has a key, and --help lists them all.
    assert {a for _, a in keys.KEYMAP.values()} == set(range(len(ACTIONS))) | {keys.ABORT}
    text = keys.keys_help()
    for label, _ in keys.KEYMAP.values():
        assert label in text
    for name in ACTIONS:
        assert name in text


def test_scripted_episode(env, scenario, tmp_path):
    left, up, space = ord("A"), 265, 32
    # A key is latched: None carries the held action on, Space releases it.
    pressed = [left, None, None, up, None, space, None]
    held = [4, 4, 4, 0, 0, NOOP, NOOP]
    d = recorder.run_scripted(env, scenario, pressed, seed=3, operator="tester")
    assert len(d) == 1 and int(d.lengths[0]) == len(pressed)
    masks = d.masks[0, : len(pressed)]
    expected = [a if masks[t, a] else NOOP for t, a in enumerate(held)]
    np.testing.assert_array_equal(d.actions[0, : len(pressed)], expected)
    assert np.all(d.actions[0, len(pressed) :] == NOOP)
    assert d.actions.shape == (1, env.config.max_decisions)
    # Recorded before each decision: the first row is the scenario's start pose.
    np.testing.assert_allclose(d.qpos[0, 0], scenario.start_qpos, atol=1e-6)
    assert not np.allclose(d.qpos[0, 1], d.qpos[0, 0])  # the arm moved
    np.testing.assert_array_equal(d.qpos[0, -1], d.qpos[0, len(pressed)])  # frozen padding
    assert d.meta["demonstrator"] == "human" and d.meta["operator"] == "tester"
    assert d.meta["seed"] == 3 and d.meta["format_version"] == demos.FORMAT_VERSION
    assert d.styles[0] == -1 and float(d.path_length[0]) > 0
    demos.validate_demos(d)
    path = str(tmp_path / "d.npz")
    demos.save_demos(path, d)
    back = demos.load_demos(path)
    for name in ("qpos", "obs", "actions", "masks", "lengths", "success", "collided"):
        np.testing.assert_array_equal(getattr(back, name), getattr(d, name))
    assert back.meta == d.meta


def test_masked_action_falls_back_to_noop(env, scenario):
    rec = recorder.TeleopRecorder(env, scenario)
    rec.press(ord("S"))  # boom down until the mask forbids it
    for _ in range(40):
        if rec.finished:
            break
        rec.tick()
    d = rec.to_demos()
    n = int(d.lengths[0])
    forbidden = ~d.masks[0, :n, 1]
    assert forbidden.any(), "boom down never became masked within 40 decisions"
    np.testing.assert_array_equal(np.flatnonzero(forbidden), rec.fallbacks)
    assert np.all(d.actions[0, :n][forbidden] == NOOP)
    assert d.meta["masked_fallbacks"] == len(rec.fallbacks)


def test_abort_and_empty_log(env, scenario):
    with pytest.raises(ValueError, match="aborts"):
        recorder.run_scripted(env, scenario, [ord("A"), 256])
    with pytest.raises(ValueError, match="no decision"):
        recorder.run_scripted(env, scenario, [])


def test_append_gives_two_episodes(env, scenario, tmp_path):
    path = str(tmp_path / "d.npz")
    first = recorder.run_scripted(env, scenario, [ord("A")] * 3)
    second = recorder.run_scripted(env, scenario, [ord("D")] * 2)
    recorder.save_episode(path, first)
    with pytest.raises(ValueError, match="exists"):
        recorder.save_episode(path, second)
    assert len(demos.load_demos(path)) == 1  # the refused write left the file as it was
    recorder.save_episode(path, second, append=True)
    both = demos.load_demos(path)
    assert len(both) == 2
    np.testing.assert_array_equal(both.lengths, [3, 2])
    np.testing.assert_array_equal(both.actions[1, :2], second.actions[0, :2])


@pytest.fixture
def scenario_file(tmp_path):
    path = str(tmp_path / "s.npz")
    ex.save_scenarios(path, ex.sample_scenarios(2, seed=5))
    return path


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error:") and "Traceback" not in err
    return err


def test_cli_without_display(monkeypatch, capsys, tmp_path, scenario_file):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = str(tmp_path / "d.npz")
    argv = ["teleop", "--scenarios", scenario_file, "--index", "0", "--out", out]
    assert cli.main(argv) == 2
    assert "no display" in _one_error_line(capsys)
    assert not os.path.exists(out)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--index", "2", "--out", "{tmp}/d.npz"], "--index"),
        (["--index", "-1", "--out", "{tmp}/d.npz"], "--index"),
        (["--index", "0", "--out", "{tmp}/missing/d.npz"], "does not exist"),
        (["--index", "0", "--out", "{tmp}/existing.npz"], "--append"),
    ],
)
def test_cli_checks_before_opening(monkeypatch, capsys, tmp_path, scenario_file, argv, message):
    monkeypatch.setattr(recorder, "has_display", lambda: True)

    def no_viewer(*args, **kwargs):
        raise AssertionError("the viewer must not open")

    monkeypatch.setattr(session, "run_viewer", no_viewer)
    (tmp_path / "existing.npz").write_bytes(b"keep me")
    argv = ["teleop", "--scenarios", scenario_file] + [
        a.replace("{tmp}", str(tmp_path)) for a in argv
    ]
    assert cli.main(argv) == 2
    assert message in _one_error_line(capsys)
    assert (tmp_path / "existing.npz").read_bytes() == b"keep me"
    assert not os.path.exists(tmp_path / "d.npz")


def test_cli_append_with_a_stand_in_viewer(env, monkeypatch, capsys, tmp_path, scenario_file):
    """The CLI's whole path with the window replaced by a key log (the viewer needs a screen)."""
    monkeypatch.setattr(recorder, "has_display", lambda: True)
    logs = iter([[ord("A")] * 2, [ord("Q")] * 3])

    passed = []

    def scripted_viewer(env_, scenario, seed=0, *, meta=None, operator=None, **options):
        passed.append(options)
        return recorder.run_scripted(env, scenario, next(logs), seed, meta, operator)

    monkeypatch.setattr(session, "run_viewer", scripted_viewer)
    out = str(tmp_path / "d.npz")
    base = ["teleop", "--scenarios", scenario_file, "--out", out]
    assert cli.main(base + ["--index", "0", "--seed", "4", "--overview", "0.5"]) == 0
    assert passed[0] == {"overhead_s": 0.5, "dead_zone": names.GAMEPAD_DEAD_ZONE}
    assert cli.main(base + ["--index", "1"]) == 2  # exists, no --append
    capsys.readouterr()
    assert cli.main(base + ["--index", "1", "--append", "--operator", "ana"]) == 0
    assert "2 episodes" in capsys.readouterr().out
    d = demos.load_demos(out)
    np.testing.assert_array_equal(d.lengths, [2, 3])
    assert d.meta["index"] == 0 and d.meta["seed"] == 4  # the first set's metadata is kept
    np.testing.assert_allclose(d.scenarios.rock_xy[1], ex.load_scenarios(scenario_file).rock_xy[1])


def test_viewer_scene_is_set_from_the_scenario(env, scenario):
    model, data = recorder.viewer_model_data(env, scenario)
    assert model.geom_size[model.geom("rock").id, 0] == pytest.approx(float(scenario.rock_radius))
    np.testing.assert_allclose(data.qpos, scenario.start_qpos, atol=1e-6)
    rock_body = model.body("rock").mocapid[0]
    np.testing.assert_allclose(data.mocap_pos[rock_body, :2], scenario.rock_xy, atol=1e-5)
    hf = model.hfield("terrain").id
    size = model.hfield_nrow[hf] * model.hfield_ncol[hf]
    adr = model.hfield_adr[hf]
    expected = terrain.to_hfield_data(np.asarray(env.terrain_heights(scenario)))
    np.testing.assert_allclose(model.hfield_data[adr : adr + size], expected, atol=1e-6)
    assert model is not env.mj_model  # the environment's own model is left untouched


def test_cli_abort_exits_0_and_writes_nothing(monkeypatch, capsys, tmp_path, scenario_file):
    monkeypatch.setattr(recorder, "has_display", lambda: True)
    monkeypatch.setattr(session, "run_viewer", lambda *args, **kwargs: None)  # aborted
    out = str(tmp_path / "d.npz")
    argv = ["teleop", "--scenarios", scenario_file, "--index", "0", "--out", out]
    assert cli.main(argv + ["--dead-zone", "0.1"]) == 0
    captured = capsys.readouterr()
    assert (
        captured.out.strip()
        == f"teleop: aborted before the episode ended; nothing written to {out}"
    )
    assert captured.err == ""
    assert not os.path.exists(out)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--overview", "-1"], "--overview"),
        (["--overview", "nan"], "--overview"),
        (["--dead-zone", "1"], "--dead-zone"),
        (["--dead-zone", "-0.1"], "--dead-zone"),
    ],
)
def test_cli_rejects_bad_options(monkeypatch, capsys, tmp_path, scenario_file, flags, message):
    monkeypatch.setattr(recorder, "has_display", lambda: True)
    monkeypatch.setattr(session, "run_viewer", lambda *a, **k: pytest.fail("must not open"))
    out = str(tmp_path / "d.npz")
    argv = ["teleop", "--scenarios", scenario_file, "--index", "0", "--out", out]
    assert cli.main(argv + flags) == 2
    assert message in _one_error_line(capsys)
    assert not os.path.exists(out)


def test_cli_display_without_a_server(monkeypatch, capsys, tmp_path, scenario_file):
    """DISPLAY names a display nobody serves: the window cannot open, one error line, exit 2."""
    monkeypatch.setenv("DISPLAY", ":97531")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = str(tmp_path / "d.npz")
    argv = ["teleop", "--scenarios", scenario_file, "--index", "0", "--out", out]
    assert cli.main(argv) == 2
    assert "cannot open a window" in _one_error_line(capsys)
    assert not os.path.exists(out)


def test_gamepad_action():
    dz = names.GAMEPAD_DEAD_ZONE
    assert keys.gamepad_action(0.0, 0.0, 0.0) is None
    assert keys.gamepad_action(dz, -dz, dz) is None  # at the dead zone: still centred
    assert keys.gamepad_action(-0.9, 0.0, 0.0) == 4  # left stick left: swing left
    assert keys.gamepad_action(0.9, 0.0, 0.0) == 5
    assert keys.gamepad_action(0.0, -0.9, 0.0) == 0  # left stick forward (GLFW y < 0): boom up
    assert keys.gamepad_action(0.0, 0.9, 0.0) == 1
    assert keys.gamepad_action(0.0, 0.0, -0.9) == 3  # right stick forward: stick out
    assert keys.gamepad_action(0.0, 0.0, 0.9) == 2
    # The strongest deflection wins, one action per decision.
    assert keys.gamepad_action(0.5, -0.7, 0.6) == 0
    assert keys.gamepad_action(-0.8, 0.7, -0.79) == 4
    assert keys.gamepad_action(0.3, 0.1, 0.35, dead_zone=0.32) == 2
    assert keys.gamepad_action(0.3, 0.0, 0.0, dead_zone=0.32) is None
    assert keys.gamepad_action(float("nan"), 0.0, 0.6) == 2  # a broken axis counts as centred
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="dead zone"):
            keys.gamepad_action(0.0, 0.0, 0.0, dead_zone=bad)
    text = keys.gamepad_help()
    for name in ACTIONS[:-1]:
        assert name in text


def test_stick_latches_changes_and_keys_win_meanwhile(env, scenario):
    rec = recorder.TeleopRecorder(env, scenario)
    rec.stick(None)  # no pad, or a centred one: nothing changes
    assert rec.held is None
    rec.stick(5)
    assert (rec.held, rec.held_by) == (5, "gamepad")
    rec.press(ord("Q"))  # a key while the stick stays pushed: the key is held
    rec.stick(5)
    assert (rec.held, rec.held_by) == (2, "keyboard")
    rec.stick(None)  # the stick springs back to the centre: no-op
    assert rec.held == NOOP
    rec.stick(0)
    allowed = bool(np.asarray(rec.state.allowed)[0])
    assert rec.tick() == (0 if allowed else NOOP)
    with pytest.raises(ValueError, match="gamepad action"):
        rec.stick(7)


def test_overlay_shows_action_decisions_time_clearance_and_outcome(env, scenario):
    rec = recorder.TeleopRecorder(env, scenario)
    left, right = teleop_text.overlay_text(rec, countdown_s=3.24)
    rows = dict(zip(left.splitlines(), right.splitlines(), strict=True))
    assert rows["Control starts in"].startswith("3.2 s")
    assert rows["Held action"] == "none (no-op)"
    assert rows["Decision"] == f"0 / {env.config.max_decisions}"
    assert rows["Time left"] == f"{env.config.max_decisions * env.config.decision_dt:.1f} s"
    clear = rec.clearances()
    nearest = int(np.argmin(clear[:2]))
    name = ("rock", "rover")[nearest]
    assert rows["Nearest obstacle"] == f"{name} {clear[nearest]:.2f} m"
    np.testing.assert_allclose(np.asarray(rec.state.min_clearance), clear[:2].min(), atol=1e-5)
    rec.press(ord("D"))
    for _ in range(3):
        rec.tick()
    left, right = teleop_text.overlay_text(rec, gamepad="Pad 1")
    rows = dict(zip(left.splitlines(), right.splitlines(), strict=True))
    assert "Control starts in" not in rows
    assert rows["Held action"] == "swing right  [D / Right]"
    assert rows["Decision"] == f"3 / {env.config.max_decisions}"
    assert rows["Time left"] == f"{(env.config.max_decisions - 3) * env.config.decision_dt:.1f} s"
    assert rows["Gamepad"] == "Pad 1"
    assert teleop_text.outcome_text(rec) == "" and rec.outcome is None
    while not rec.done:
        rec.tick()
    assert rec.outcome in ("success", "collision", "timeout")
    banner = teleop_text.outcome_text(rec)
    assert banner.lower().startswith(rec.outcome)
    hit = rec.state.replace(
        done=np.bool_(True),
        success=np.bool_(False),
        collided=np.bool_(True),
        collided_with=np.array([c == "rover" for c in collision.COLLIDERS]),
    )
    rec.state = hit
    assert teleop_text.outcome_text(rec) == "COLLISION with rover"


def test_window_help_lists_every_binding():
    shown, meanings = teleop_text.help_text()
    for label, _ in keys.KEYMAP.values():
        assert label in shown
    assert "gamepad" in shown and "mouse" in shown
    assert len(shown.splitlines()) == len(meanings.splitlines())
    # The one-row version shown during control names every key too.
    title, row = teleop_text.help_text(compact=True)
    assert title == "Keys" and "\n" not in row
    for label, _ in keys.KEYMAP.values():
        assert label in row


def test_overlay_shows_the_hydraulic_machines_payload_and_lag(scenario):
    """On the hydraulic machine the overlay names it with the episode's payload, and the joint
    speeds it shows let the operator feel the swing's inertia: torque-limited, the swing gains
    speed decision after decision and is still far from its 0.6 rad/s after four."""
    from excavator_jax.sim.config import EnvConfig
    from excavator_jax.sim.env import make_env

    hydraulic = make_env(EnvConfig(dynamics="hydraulic"))
    rec = recorder.TeleopRecorder(hydraulic, scenario)
    rows = dict(zip(*(s.splitlines() for s in teleop_text.overlay_text(rec)), strict=True))
    assert rows["Machine"] == f"hydraulic, payload {float(scenario.payload_kg):.0f} kg"
    assert rows["Joint speeds"] == "swing +0.00  boom +0.00  stick +0.00 rad/s"
    right = bool(np.asarray(rec.state.allowed)[ACTIONS.index("swing_right")])
    rec.press(ord("D") if right else ord("A"))
    sign = -1.0 if right else 1.0  # swing right turns clockwise: negative speeds
    speeds = []
    for _ in range(4):
        rec.tick()
        speeds.append(sign * float(np.asarray(rec.state.data.qvel)[0]))
    rows = dict(zip(*(s.splitlines() for s in teleop_text.overlay_text(rec)), strict=True))
    assert rows["Joint speeds"].startswith(f"swing {sign * speeds[-1]:+.2f}")
    assert 0.0 < speeds[0] < speeds[1] < speeds[2] < speeds[3] < 0.3  # rad/s: accelerating
