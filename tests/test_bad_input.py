"""Bad input on the command line: one line naming what is wrong and where, exit 2, nothing written.

Every subcommand that reads a file or writes one is fed each kind of bad input. The output
folder is compared before and after, so a created file, a leftover temporary file or a changed
pre-existing output all fail the test. Inputs are rejected before any compilation, so the whole
matrix runs in seconds.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from flax import nnx

from excavator_jax.agents import bc
from excavator_jax.apps.cli import main
from excavator_jax.core import fileio
from excavator_jax.runs import demos
from excavator_jax.sim.env import OBS_SIZE
from excavator_jax.sim.scenarios import save_scenarios


@pytest.fixture(scope="module")
def good(tmp_path_factory, scenarios, still_demos):
    """Valid inputs of every kind: scenarios, demos, an IRL fit and a BC checkpoint."""
    root = tmp_path_factory.mktemp("good")
    paths = {k: str(root / n) for k, n in [("scenarios", "s.npz"), ("demos", "d.npz")]}
    paths |= {"fit": str(root / "fit.json"), "bc": str(root / "bc")}
    save_scenarios(paths["scenarios"], scenarios[:3])
    demos.save_demos(paths["demos"], still_demos)
    fileio.write_json(paths["fit"], {"params": {"r": [0.3, 0.7], "gamma": [0.5, 0.9], "eta": 0.1}})
    model = bc.MLP(OBS_SIZE, width=8, depth=1, rngs=nnx.Rngs(0))
    bc.save_bc(model, bc.BCConfig(width=8, depth=1), paths["bc"])
    return paths


# --------------------------------------------------------------------------------------------
# Ways to spoil an input. Each takes (good paths, folder for the bad copy) and returns
# (the bad input, a regex the error line must match). The bad file's name is in every regex.
# --------------------------------------------------------------------------------------------


def _arrays(path):
    with np.load(path) as data:
        return dict(data)


def _rewrite(src, folder, name, change):
    arrays = _arrays(src)
    change(arrays)
    path = os.path.join(folder, name)
    np.savez(path, **arrays)
    return path


def _truncated(src, folder, name):
    path = os.path.join(folder, name)
    data = Path(src).read_bytes()
    Path(path).write_bytes(data[: len(data) // 2])
    return path


def _corrupt(src, folder, name):
    path = os.path.join(folder, name)
    data = bytearray(Path(src).read_bytes())
    middle = len(data) // 3
    data[middle : middle + 16] = b"\xff" * 16
    Path(path).write_bytes(bytes(data))
    return path


def _set(key, fn):
    def change(arrays):
        arrays[key] = fn(arrays[key])

    return change


def _drop(key):
    return lambda arrays: arrays.pop(key)


def _at(index, value):
    def fn(x):
        x = x.copy()
        x[index] = value
        return x

    return fn


def _meta_version(version):
    def change(arrays):
        meta = json.loads(str(arrays["meta_json"]))
        arrays["meta_json"] = np.asarray(json.dumps(dict(meta, format_version=version)))

    return change


def _file_case(kind, make, match):
    def case(paths, folder):
        name = f"bad_{kind}.npz"
        return make(paths[kind], folder, name), rf"{name}.*{match}|{match}.*{name}"

    return case


def _rewrite_case(kind, change, match):
    return _file_case(kind, lambda src, folder, name: _rewrite(src, folder, name, change), match)


def _missing_case(kind):
    def case(paths, folder):
        return os.path.join(folder, "absent.npz"), r"no such file .*absent\.npz"

    return case


SCENARIO_CASES = {
    "truncated": _file_case("scenarios", _truncated, "cannot read"),
    "corrupt": _file_case("scenarios", _corrupt, "cannot read"),
    "version": _rewrite_case(
        "scenarios", _set("format_version", lambda v: np.int32(7)), "format_version 7"
    ),
    "missing-key": _rewrite_case("scenarios", _drop("rock_xy"), "missing field.*rock_xy"),
    "dtype": _rewrite_case(
        "scenarios", _set("rock_radius", lambda x: x.astype(str)), "rock_radius: expected real"
    ),
    "shape": _rewrite_case(
        "scenarios", _set("rock_xy", lambda x: x[:, :1]), r"rock_xy: expected shape \(n, 2\)"
    ),
    "nan": _rewrite_case(
        "scenarios", _set("rock_radius", _at(1, np.nan)), "rock_radius: NaN or inf in episode 1"
    ),
    "inf": _rewrite_case(
        "scenarios", _set("rover_speed", _at(2, np.inf)), "rover_speed: NaN or inf in episode 2"
    ),
    "missing-path": _missing_case("scenarios"),
}

DEMOS_CASES = {
    "truncated": _file_case("demos", _truncated, "cannot read"),
    "corrupt": _file_case("demos", _corrupt, "cannot read"),
    "version": _rewrite_case("demos", _meta_version(5), "format_version 5, expected 1"),
    "missing-key": _rewrite_case("demos", _drop("lengths"), "missing key.*lengths"),
    "dtype": _rewrite_case("demos", _set("qpos", lambda x: x.astype(str)), "qpos: expected floats"),
    "shape": _rewrite_case(
        "demos", _set("masks", lambda x: x[..., :3]), r"masks: expected shape \(3, 150, 7\)"
    ),
    "nan": _rewrite_case(
        "demos", _set("qpos", _at((1, 2, 0), np.nan)), "qpos: NaN or inf at episode 1, timestep 2"
    ),
    "inf": _rewrite_case(
        "demos", _set("obs", _at((2, 4, 3), np.inf)), "obs: NaN or inf at episode 2, timestep 4"
    ),
    "action-range": _rewrite_case(
        "demos",
        _set("actions", _at((1, 3), 9)),
        "actions: 9 at episode 1, timestep 3 outside 0..6",
    ),
    "missing-path": _missing_case("demos"),
}


def _spec_unknown(paths, folder):
    return "bogus", "unknown spec 'bogus'"


def _spec_irl_missing(paths, folder):
    return f"irl:{folder}/absent.json", r"no such file .*absent\.json"


def _spec_irl_nan(paths, folder):
    path = os.path.join(folder, "nan.json")
    Path(path).write_text('{"params": {"r": [NaN, 0.7], "gamma": [0.5, 0.9], "eta": 0.1}}')
    return f"irl:{path}", r"nan\.json.*params\['r'\]"


def _spec_bc_nan(paths, folder):
    path = os.path.join(folder, "bc_nan")
    shutil.copytree(paths["bc"], path)
    arrays = _arrays(os.path.join(path, "params.npz"))
    arrays["head/kernel"] = arrays["head/kernel"] * np.nan
    np.savez(os.path.join(path, "params.npz"), **arrays)
    return f"bc:{path}", r"bc_nan/params\.npz: head/kernel holds NaN or inf"


SPEC_CASES = {
    "unknown-spec": _spec_unknown,
    "irl-missing": _spec_irl_missing,
    "irl-nan": _spec_irl_nan,
    "bc-nan": _spec_bc_nan,
}

OUTPUT_CASES = ("read-only", "parent-is-file", "missing-folder", "out-is-other")

COMMANDS = {
    # command: (inputs it reads: {argument name: case table}, output name, output is a folder)
    "scenarios": ({}, "out.npz", False),
    "demos": ({"scenarios": SCENARIO_CASES, "policy": SPEC_CASES}, "out.npz", False),
    "fit": ({"demos": DEMOS_CASES}, "out.json", False),
    "evaluate": ({"scenarios": SCENARIO_CASES, "policy": SPEC_CASES}, "out.json", False),
    "train-bc": ({"demos": DEMOS_CASES}, "outbc", True),
    "reproduce": ({}, "outdir", True),
}


def _argv(command, inputs, out):
    return {
        "scenarios": ["scenarios", "--n", "2", "--out", out],
        "demos": ["demos", "--scenarios", inputs["scenarios"], "--policy", inputs["policy"]],
        "fit": ["fit", "--demos", inputs["demos"], "--chains", "1", "--warmup", "4"],
        "evaluate": ["evaluate", "--scenarios", inputs["scenarios"], "--policy", inputs["policy"]],
        "train-bc": ["train-bc", "--demos", inputs["demos"], "--grid", "none"],
        "reproduce": ["reproduce", "--quick"],
    }[command] + ([] if command == "scenarios" else ["--out", out])


MATRIX = [
    (command, argument, case)
    for command, (reads, _, _) in COMMANDS.items()
    for argument, cases in reads.items()
    for case in cases
] + [(command, "out", case) for command in COMMANDS for case in OUTPUT_CASES]


def _snapshot(folder: Path) -> dict:
    return {
        str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else "folder")
        for p in sorted(folder.rglob("*"))
    }


@pytest.fixture
def deny_writes(monkeypatch):
    """``deny(folder)``: the folder behaves as read-only for this process, even as root.

    ``os.access`` reports it unwritable (what the CLI checks first) and creating a file in it
    fails with ``PermissionError`` (what a write would meet), as on a read-only file system.
    """
    access, mkstemp = os.access, tempfile.mkstemp

    def deny(folder):
        folder = os.path.abspath(folder)
        inside = lambda p: (
            os.path.abspath(p) == folder or os.path.abspath(p).startswith(folder + "/")
        )

        def fake_access(path, mode, *args, **kwargs):
            if mode & os.W_OK and inside(path):
                return False
            return access(path, mode, *args, **kwargs)

        def fake_mkstemp(*args, dir=None, **kwargs):
            if dir is not None and inside(dir):
                raise PermissionError(13, "Permission denied", dir)
            return mkstemp(*args, dir=dir, **kwargs)

        monkeypatch.setattr(os, "access", fake_access)
        monkeypatch.setattr(tempfile, "mkstemp", fake_mkstemp)

    return deny


@pytest.mark.parametrize(("command", "argument", "case"), MATRIX)
def test_bad_input_one_line_exit_2_nothing_written(
    tmp_path, capsys, good, deny_writes, command, argument, case
):
    reads, out_name, out_is_folder = COMMANDS[command]
    bad_dir, out_dir = tmp_path / "in", tmp_path / "out"
    bad_dir.mkdir()
    out_dir.mkdir()
    inputs = {"scenarios": good["scenarios"], "demos": good["demos"], "policy": "random"}
    out = str(out_dir / out_name)
    if argument != "out":
        inputs[argument], match = reads[argument][case](good, str(bad_dir))
        existing = [False, True]  # then once more with an output already there
    elif case == "read-only":
        deny_writes(out_dir)
        match = r"out.*is not writable"
        existing = [False, True]
    elif case == "parent-is-file":
        (out_dir / "file").write_text("a file")
        out, match = str(out_dir / "file" / out_name), r"out/file' is a file, not a folder"
        existing = [False]
    elif case == "missing-folder":
        out, match = str(out_dir / "absent" / out_name), r"out/absent' does not exist"
        existing = [False]
    else:  # the output exists as the other kind: a folder for a file, a file for a folder
        other = out_dir / out_name
        other.write_text("a file") if out_is_folder else other.mkdir()
        match = "exists and is not a folder" if out_is_folder else "is a folder, expected a file"
        match = rf"{out_name}: {match}"
        existing = [False]
    argv = _argv(command, inputs, out)
    for pre_existing in existing:
        if pre_existing:  # a result of an earlier run, to be left exactly as it was
            if out_is_folder:
                os.makedirs(out, exist_ok=True)
                Path(out, "earlier.txt").write_text("earlier result")
            else:
                Path(out).write_bytes(b"earlier result")
        before = _snapshot(out_dir)
        assert main(argv) == 2
        captured = capsys.readouterr()
        err = captured.err.strip()
        assert len(err.splitlines()) == 1, err
        assert err.startswith("error: ") and "Traceback" not in err
        assert re.search(match, err), f"{match!r} not in {err!r}"
        assert _snapshot(out_dir) == before


def test_a_failing_write_reports_the_output_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    """The folder passes the up-front check but creating the file fails (e.g. a read-only
    mount that ``os.access`` does not see): still one line naming the output, exit 2."""
    out = tmp_path / "s.npz"
    out.write_bytes(b"earlier result")
    mkstemp = tempfile.mkstemp

    def fail(*args, dir=None, **kwargs):
        if dir == str(tmp_path):
            raise OSError(30, "Read-only file system", dir)
        return mkstemp(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", fail)
    assert main(["scenarios", "--n", "2", "--seed", "5", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"{out}: cannot write in" in err and "Read-only file system" in err
    assert os.listdir(tmp_path) == ["s.npz"] and out.read_bytes() == b"earlier result"
