"""Teleoperation headless: key bindings, scripted episodes, the append path, the CLI's checks."""

import os

import numpy as np
import pytest

import excavator_jax as ex
from excavator_jax import cli, demos, teleop, terrain
from excavator_jax.env import ACTIONS, NOOP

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
    256: teleop.ABORT,
    259: teleop.ABORT,
}


@pytest.fixture(scope="module")
def scenario():
    return ex.sample_scenarios(2, seed=5)[0]


def test_key_to_action_documented_and_unknown():
    assert set(teleop.KEYMAP) == set(DOCUMENTED)
    for key, action in DOCUMENTED.items():
        assert teleop.key_to_action(key) == action
    assert teleop.key_to_action(ord("Z")) is None
    assert teleop.key_to_action(ord("w")) is None  # GLFW sends uppercase codes only
    assert teleop.key_to_action(None) is None
    # Every action has a key, and --help lists them all.
    assert {a for _, a in teleop.KEYMAP.values()} == set(range(len(ACTIONS))) | {teleop.ABORT}
    text = teleop.keys_help()
    for label, _ in teleop.KEYMAP.values():
        assert label in text
    for name in ACTIONS:
        assert name in text


def test_scripted_episode(env, scenario, tmp_path):
    left, up, space = ord("A"), 265, 32
    # A key is latched: None carries the held action on, Space releases it.
    keys = [left, None, None, up, None, space, None]
    held = [4, 4, 4, 0, 0, NOOP, NOOP]
    d = teleop.run_scripted(env, scenario, keys, seed=3, operator="tester")
    assert len(d) == 1 and int(d.lengths[0]) == len(keys)
    masks = d.masks[0, : len(keys)]
    expected = [a if masks[t, a] else NOOP for t, a in enumerate(held)]
    np.testing.assert_array_equal(d.actions[0, : len(keys)], expected)
    assert np.all(d.actions[0, len(keys) :] == NOOP)
    assert d.actions.shape == (1, env.config.max_decisions)
    # Recorded before each decision: the first row is the scenario's start pose.
    np.testing.assert_allclose(d.qpos[0, 0], scenario.start_qpos, atol=1e-6)
    assert not np.allclose(d.qpos[0, 1], d.qpos[0, 0])  # the arm moved
    np.testing.assert_array_equal(d.qpos[0, -1], d.qpos[0, len(keys)])  # frozen padding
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
    rec = teleop.TeleopRecorder(env, scenario)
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
        teleop.run_scripted(env, scenario, [ord("A"), 256])
    with pytest.raises(ValueError, match="no decision"):
        teleop.run_scripted(env, scenario, [])


def test_append_gives_two_episodes(env, scenario, tmp_path):
    path = str(tmp_path / "d.npz")
    first = teleop.run_scripted(env, scenario, [ord("A")] * 3)
    second = teleop.run_scripted(env, scenario, [ord("D")] * 2)
    teleop.save_episode(path, first)
    with pytest.raises(ValueError, match="exists"):
        teleop.save_episode(path, second)
    assert len(demos.load_demos(path)) == 1  # the refused write left the file as it was
    teleop.save_episode(path, second, append=True)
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
    monkeypatch.setattr(teleop.sys, "platform", "linux")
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
    monkeypatch.setattr(teleop, "has_display", lambda: True)

    def no_viewer(*args, **kwargs):
        raise AssertionError("the viewer must not open")

    monkeypatch.setattr(teleop, "run_viewer", no_viewer)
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
    monkeypatch.setattr(teleop, "has_display", lambda: True)
    logs = iter([[ord("A")] * 2, [ord("Q")] * 3])

    def scripted_viewer(env_, scenario, seed=0, *, meta=None, operator=None):
        return teleop.run_scripted(env, scenario, next(logs), seed, meta, operator)

    monkeypatch.setattr(teleop, "run_viewer", scripted_viewer)
    out = str(tmp_path / "d.npz")
    base = ["teleop", "--scenarios", scenario_file, "--out", out]
    assert cli.main(base + ["--index", "0", "--seed", "4"]) == 0
    assert cli.main(base + ["--index", "1"]) == 2  # exists, no --append
    capsys.readouterr()
    assert cli.main(base + ["--index", "1", "--append", "--operator", "ana"]) == 0
    assert "2 episodes" in capsys.readouterr().out
    d = demos.load_demos(out)
    np.testing.assert_array_equal(d.lengths, [2, 3])
    assert d.meta["index"] == 0 and d.meta["seed"] == 4  # the first set's metadata is kept
    np.testing.assert_allclose(d.scenarios.rock_xy[1], ex.load_scenarios(scenario_file).rock_xy[1])


def test_viewer_scene_is_set_from_the_scenario(env, scenario):
    model, data = teleop.viewer_model_data(env, scenario)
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
