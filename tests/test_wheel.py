"""The package as a user installs it: a wheel that holds every module and asset, and whose
``excavator-jax bench`` runs with no source checkout in reach."""

import importlib.metadata
import json
import os
import pathlib
import shutil
import site
import subprocess
import sys
import zipfile

import pytest
from test_bench import CONTRACT

pytestmark = pytest.mark.slow  # end to end: left out of the fast tier

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: What setuptools builds the wheel from (README.md is its long description).
SOURCES = ("pyproject.toml", "README.md", "excavator_jax")

#: The oldest setuptools that reads pyproject's SPDX ``license`` string.
SETUPTOOLS_MIN = 77


def _run(argv, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=600, **kwargs)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> pathlib.Path:
    """The wheel, built offline by this environment's setuptools from a copy of the sources (a
    build in the checkout would leave ``build/`` and ``*.egg-info`` there)."""
    major = int(importlib.metadata.version("setuptools").split(".")[0])
    if major < SETUPTOOLS_MIN:
        pytest.skip(
            f"setuptools {major} < {SETUPTOOLS_MIN} cannot build the wheel offline "
            '(pip install -e ".[dev]" brings a newer one)'
        )
    src, dist = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("dist")
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(ROOT / name, src / name)
    pip = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
    built = _run([*pip, "--no-index", "-q", "-w", str(dist), str(src)])
    assert built.returncode == 0, built.stderr[-4000:]
    (path,) = dist.glob("excavator_jax-*.whl")
    return path


def test_the_wheel_holds_every_module_and_asset(wheel):
    package = ROOT / "excavator_jax"
    sources = {
        str(p.relative_to(ROOT))
        for p in package.rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    }
    names = set(zipfile.ZipFile(wheel).namelist())
    assert sources - names == set()
    assert "excavator_jax/assets/excavator.xml" in names
    assert "excavator_jax/studies/bench/native.py" in names


def test_bench_runs_from_the_installed_wheel(wheel, tmp_path):
    """A fresh virtual environment holds the wheel and borrows this one's dependencies (a path,
    so that no editable install of this checkout comes along); ``excavator-jax bench`` runs from
    a folder outside the checkout, with nothing of it on the path."""
    venv = tmp_path / "venv"
    made = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    assert made.returncode == 0, made.stderr
    python = venv / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps"]
    installed = _run([*pip, "--no-index", "-q", str(wheel)])
    assert installed.returncode == 0, installed.stderr[-4000:]
    where = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    purelib = pathlib.Path(where.stdout.strip())
    (purelib / "_dependencies.pth").write_text("\n".join(site.getsitepackages()) + "\n")

    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    found = _run(
        [str(python), "-c", "import excavator_jax; print(excavator_jax.__file__)"],
        cwd=work,
        env=env,
    )
    assert found.returncode == 0, found.stderr
    assert pathlib.Path(found.stdout.strip()).is_relative_to(purelib), found.stdout
    assert not pathlib.Path(found.stdout.strip()).is_relative_to(ROOT)

    argv = [str(venv / "bin" / "excavator-jax"), "bench", "--quick", "--only", "env"]
    bench = _run([*argv, "--out", "B.json"], cwd=work, env=env)
    assert bench.returncode == 0, bench.stderr[-4000:]
    record = json.loads((work / "B.json").read_text())
    assert list(record) == ["env", "machine"]
    assert set(record["env"]) == CONTRACT["env"]
    assert record["env"]["jax_steps_per_s"] > 0 and record["env"]["native_steps_per_s"] > 0
    assert "wrote B.json" in bench.stdout
