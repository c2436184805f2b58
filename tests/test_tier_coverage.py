"""The fast tier's checks: `experiments.tier_coverage` (a module counts as touched when a line of
its functions ran) and `experiments.tier_share` (its share of the suite's CPU)."""

import json
import textwrap

from experiments import tier_coverage

SOURCE = textwrap.dedent(
    '''
    """A module."""
    import math

    LIMIT = 3


    def f(x):
        """Its docstring."""
        y = x + 1
        return y


    class A:
        def g(self):
            def inner():
                return 2

            return inner()
    '''
)


def test_body_lines_are_the_statements_inside_functions_without_docstrings():
    lines = tier_coverage.body_lines(SOURCE)
    source = SOURCE.splitlines()
    assert {source[i - 1].strip() for i in lines} == {
        "y = x + 1",
        "return y",
        "def inner():",
        "return 2",
        "return inner()",
    }


def test_an_imported_module_is_not_touched_until_a_function_body_runs():
    source = SOURCE.splitlines()
    at_import = {i + 1 for i, line in enumerate(source) if line and not line.startswith(" ")}
    assert not tier_coverage.touched(SOURCE, at_import)
    inner = next(i + 1 for i, line in enumerate(source) if "return 2" in line)
    assert tier_coverage.touched(SOURCE, at_import | {inner})


def test_a_module_of_constants_is_touched_when_imported():
    assert tier_coverage.touched("X = 1\n", {1})
    assert tier_coverage.touched("", set())  # an empty __init__.py, imported
    assert not tier_coverage.touched("X = 1\n", None)


def test_verdicts_name_every_package_module(tmp_path):
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "m.py").write_text(SOURCE)
    (package / "sub" / "n.py").write_text("def h():\n    return 1\n")
    body = next(i + 1 for i, line in enumerate(SOURCE.splitlines()) if "y = x + 1" in line)
    files = {package / "__init__.py": [], package / "sub" / "m.py": [body]}
    report = {"files": {str(path): {"executed_lines": lines} for path, lines in files.items()}}
    assert tier_coverage.verdicts(report, package) == {
        "pkg/__init__.py": True,
        "pkg/sub/m.py": True,
        "pkg/sub/n.py": False,
    }


def test_the_command_passes_only_when_every_package_module_is_touched(tmp_path):
    every = {
        str(path): {"executed_lines": sorted(tier_coverage.body_lines(path.read_text()))}
        for path in tier_coverage.modules()
    }
    report, out = tmp_path / "coverage.json", tmp_path / "verdicts.json"
    report.write_text(json.dumps({"files": every}))
    assert tier_coverage.main(["--json", str(report), "--out", str(out)]) == 0
    verdicts = json.loads(out.read_text())
    assert verdicts["touched"] == verdicts["modules"] == len(every) and verdicts["missing"] == []
    left_out = next(name for name in every if name.endswith("runs/fitting.py"))
    report.write_text(json.dumps({"files": {k: v for k, v in every.items() if k != left_out}}))
    assert tier_coverage.main(["--json", str(report)]) == 1
    assert tier_coverage.main(["--json", str(report), "--out", str(out)]) == 1
    assert json.loads(out.read_text())["missing"] == ["excavator_jax/runs/fitting.py"]


def test_the_tier_s_share_is_its_median_cpu_over_the_full_line_s():
    from experiments.targets import Run
    from experiments.tier_share import order, share

    assert order(3) == ["tier", "full", "full", "tier", "tier", "full"]
    run = lambda rc, user, system: Run(rc, 1.0, user, system, [0.0] * 3, [0.0] * 3)
    runs = {"tier": [run(0, 90, 10), run(0, 150, 10)], "full": [run(0, 900, 100), run(0, 700, 100)]}
    out = share(runs)
    assert out["tier_cpu_s"] == 130 and out["full_cpu_s"] == 900 and out["share"] == 0.1444
    assert out["status"] == "met" and out["passed"]
    runs["tier"][0] = run(1, 90, 10)  # a failing run is no figure
    assert share(runs)["status"] == "missed"
