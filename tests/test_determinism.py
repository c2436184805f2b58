"""Two runs with the same seed write the same files (timings aside).

The first run is in this process, the second a fresh interpreter with another hash seed, so
nothing can be shared between them but the files on disk (and JAX's compilation cache).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import excavator_jax
from excavator_jax.apps.cli import main
from excavator_jax.irl.inference.netcdf import read_draws
from excavator_jax.runs import demos

pytestmark = pytest.mark.slow  # end to end: left out of the fast tier


def _twice(argv, folder, monkeypatch):
    """Run the CLI in ``folder`` with ``--out a.json`` here, then ``--out b.json`` afresh."""
    monkeypatch.chdir(folder)
    assert main([*argv, "--out", "a.json"]) == 0
    _fresh_process([*argv, "--out", "b.json"], folder)


def _fresh_process(argv, cwd):
    """Run the CLI in a new interpreter (hash seed 1) on this checkout's package, on one CPU
    device like this process (so that it finds this process's programs in the compilation
    cache; device counts are tested in test_evaluation)."""
    root = str(Path(excavator_jax.__file__).resolve().parents[1])
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    env = dict(os.environ, PYTHONHASHSEED="1", PYTHONPATH=path, EXCAVATOR_JAX_CPU_DEVICES="1")
    subprocess.run(
        [sys.executable, "-m", "excavator_jax.apps.cli", *argv],
        cwd=cwd,
        env=env,
        check=True,
        capture_output=True,
    )


def _without_timing(path) -> str:
    """The file's text with its ``timing_s`` entry removed, formatted as the CLI writes JSON."""
    text = Path(path).read_text()
    record = json.loads(text)
    assert json.dumps(record, indent=2) + "\n" == text  # so the comparison below is byte-wise
    record.pop("timing_s")
    return json.dumps(record, indent=2) + "\n"


def test_scenarios_twice_same_arrays(tmp_path):
    for name in ("a.npz", "b.npz"):
        assert main(["scenarios", "--n", "3", "--seed", "11", "--out", str(tmp_path / name)]) == 0
    with np.load(tmp_path / "a.npz") as a, np.load(tmp_path / "b.npz") as b:
        assert a.files == b.files
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key])
            assert a[key].dtype == b[key].dtype
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_evaluate_twice_same_json_and_csv(tmp_path, monkeypatch, scenarios):
    excavator_jax.save_scenarios(str(tmp_path / "s.npz"), scenarios[:4])
    argv = ["evaluate", "--policy", "random", "--scenarios", "s.npz", "--seed", "3"]
    argv += ["--chunk-size", "3"]  # the program of test_evaluation.py's chunks of three
    _twice(argv, tmp_path, monkeypatch)
    assert _without_timing(tmp_path / "a.json") == _without_timing(tmp_path / "b.json")
    a_csv = (tmp_path / "a_episodes.csv").read_bytes()
    assert a_csv == (tmp_path / "b_episodes.csv").read_bytes()
    assert a_csv.count(b"\n") == 5


def test_fit_twice_same_json(tmp_path, monkeypatch, still_demos):
    demos.save_demos(str(tmp_path / "d.npz"), still_demos)
    # The sizes of the other small fits (tests/test_cli.py, the quick study): their programs.
    argv = ["fit", "--demos", "d.npz", "--chains", "2", "--warmup", "100", "--samples", "100"]
    argv += ["--seed", "2"]
    _twice(argv, tmp_path, monkeypatch)
    a, b = (json.loads(_without_timing(tmp_path / f"{n}.json")) for n in "ab")
    assert (a.pop("draws_file"), b.pop("draws_file")) == ("a_draws.npz", "b_draws.npz")
    assert (a.pop("netcdf_file"), b.pop("netcdf_file")) == ("a.nc", "b.nc")
    assert a == b
    assert a["diagnostics"]["samples"] == 100
    da, db = (read_draws(str(tmp_path / f"{n}.nc")) for n in "ab")
    for name in ("r", "gamma", "eta"):
        np.testing.assert_array_equal(da[name], db[name])
