"""``experiments/compile_log.py``: the suite's compilation log and its summary."""

import os
import subprocess
import sys

from experiments import compile_log

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_summary_pairs_each_compiling_line_with_its_compilation_or_cache_hit():
    line = lambda shapes: {"event": "log", "msg": f"Compiling jit(f) with global shapes {shapes}"}
    xla = lambda s: {"event": compile_log._BACKEND, "s": s}
    hit = {"event": "log", "msg": "Persistent compilation cache hit for 'jit(f)'"}
    rows = {
        "gw0": [
            dict(line("(f32[3],)"), test="tests/test_a.py::one"),
            dict(xla(2.0), test="tests/test_a.py::one"),
            dict(line("(f32[4],)"), test="tests/test_a.py::two"),
            dict(xla(3.0), test="tests/test_a.py::two"),
            dict(line("(f32[3],)"), test="tests/test_a.py::two"),
            dict(xla(1.5), test="tests/test_a.py::two"),  # the same shapes compiled again
        ],
        "gw1": [dict(line("(f32[3],)"), test="tests/test_b.py::x"), dict(hit, test="b")],
    }
    summary = compile_log.summarize(rows)
    assert summary["events"] == {compile_log._BACKEND: 6.5}
    assert summary["files"] == {"tests/test_a.py": 6.5}
    a = summary["budgets"]["tests/test_a.py"]
    assert a == {"programs": 3, "backend_compile_s": 6.5, "trace_lower_s": 0.0}
    assert "tests/test_b.py" not in summary["budgets"]  # a cache hit logged without its event
    by_shapes = sorted(summary["programs"].values(), key=lambda p: -p["xla_s"])
    three, four = by_shapes
    assert (three["compiles"], three["hits"], three["xla_s"]) == (2, 1, 3.5)
    assert three["files"] == {"tests/test_a.py*": 2, "tests/test_b.py": 1}
    assert (four["compiles"], four["hits"], four["xla_s"], four["name"]) == (1, 0, 3.0, "jit(f)")
    assert summary["names"] == {"jit(f)": {"programs": 2, "compiles": 3, "hits": 1, "xla_s": 6.5}}
    assert summary["sites"] == {"?": 2}  # lines logged without their site


def test_the_plugin_logs_a_suites_compilations(tmp_path):
    test = tmp_path / "test_tiny.py"
    test.write_text(
        "import jax, jax.numpy as jnp\n"
        "def test_sin():\n"
        "    assert float(jax.jit(lambda x: jnp.sin(x) * 2)(jnp.zeros(3))[0]) == 0.0\n"
    )
    prefix = str(tmp_path / "log")
    env = dict(os.environ, COMPILE_LOG=prefix, EXCAVATOR_JAX_CACHE="off", JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = os.pathsep.join([ROOT, env.get("PYTHONPATH", "")])
    plugin = ["-p", "experiments.compile_log", "-p", "no:xdist", "-p", "no:cacheprovider"]
    argv = [sys.executable, "-m", "pytest", str(test), "-q", *plugin, "-o", "addopts="]
    argv += ["--rootdir", str(tmp_path)]
    run = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    summary = compile_log.summarize(compile_log.read_logs(prefix))
    lambdas = [p for p in summary["programs"].values() if p["name"] == "jit(<lambda>)"]
    assert len(lambdas) == 1 and lambdas[0]["compiles"] == 1 and lambdas[0]["xla_s"] > 0
    assert list(lambdas[0]["files"]) == ["test_tiny.py*"]  # test ids are relative to the root
    assert lambdas[0]["site"] == "test_tiny.py:3:test_sin"  # the line that asked for it
    budget = summary["budgets"]["test_tiny.py"]
    assert budget["programs"] >= 1 and budget["trace_lower_s"] > 0
    assert compile_log.main([prefix, "--top", "3"]) == 0
