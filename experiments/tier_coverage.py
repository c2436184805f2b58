"""Does the fast tier touch every package module? Its coverage, module by module.

Runs the fast tier (``python -m pytest tests -m "not slow"``) under ``pytest-cov`` and says, for
each module of ``excavator_jax``, whether the tier ran any line inside one of its functions (a
module of constants and imports alone counts as touched when the tier imported it). Importing a
module runs its ``def`` lines, so executed lines alone would count every imported module as
tested; the lines of function bodies are what a test exercises.

    python -m experiments.tier_coverage [--json COV.json] [--out T.json]

``--json`` reads a coverage report written before (``pytest --cov=excavator_jax
--cov-report=json:COV.json``) instead of running the tier. The exit status is 0 when every
module is touched (and the tier, when run here, passed), 1 when one is not (they are listed).
"""

from __future__ import annotations

import argparse
import ast
import json
import pathlib
import subprocess
import sys
import tempfile

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "excavator_jax"
TIER = ("-m", "not slow")


def body_lines(source: str) -> set[int]:
    """The lines of the statements inside the functions of ``source`` (nested ones included),
    less their docstrings."""
    lines: set[int] = set()
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        body = node.body
        if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
            body = body[1:]  # the docstring
        for statement in body:
            lines.update(range(statement.lineno, statement.end_lineno + 1))
    return lines


def touched(source: str, executed: set[int] | None) -> bool:
    """Whether ``executed`` (a module's executed lines; None: never imported) reaches into one
    of its functions; a module without functions is touched when it was imported."""
    if executed is None:
        return False
    bodies = body_lines(source)
    return bool(bodies & executed) if bodies else True


def modules(package: pathlib.Path = PACKAGE) -> list[pathlib.Path]:
    return sorted(p for p in package.rglob("*.py") if "__pycache__" not in p.parts)


def verdicts(report: dict, package: pathlib.Path = PACKAGE) -> dict[str, bool]:
    """``{module path relative to the package's parent: touched}`` from a coverage JSON report;
    a module the report does not list was never imported."""
    executed = {
        pathlib.Path(name).resolve().as_posix(): set(entry["executed_lines"])
        for name, entry in report["files"].items()
    }
    root = package.parent
    out = {}
    for path in modules(package):
        lines = executed.get(path.resolve().as_posix())
        out[path.relative_to(root).as_posix()] = touched(path.read_text(), lines)
    return out


def run_tier(json_path: pathlib.Path) -> int:
    """The fast tier under coverage (its workers' data combined by pytest-cov)."""
    argv = [sys.executable, "-m", "pytest", "tests", *TIER, "--cov=excavator_jax"]
    argv += [f"--cov-report=json:{json_path}", "-p", "no:cacheprovider"]
    return subprocess.run(argv, cwd=PACKAGE.parent, check=False).returncode


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=pathlib.Path, help="a coverage JSON report to read")
    parser.add_argument("--out", type=pathlib.Path, help="write the verdicts here (JSON)")
    args = parser.parse_args(argv)
    code = None  # pytest's exit status, when the tier ran here
    with tempfile.TemporaryDirectory() as folder:
        path = args.json
        if path is None:
            path = pathlib.Path(folder) / "coverage.json"
            code = run_tier(path)
            if not path.exists():
                print(f"tier_coverage: the tier wrote no coverage report (pytest exit {code})")
                return 1
        result = verdicts(json.loads(path.read_text()))
    missing = sorted(name for name, ok in result.items() if not ok)
    summary = {"modules": len(result), "touched": len(result) - len(missing), "missing": missing}
    summary["pytest_exit"] = code  # a failing tier may have stopped short of some modules
    print(json.dumps(summary, indent=1))
    if args.out:
        args.out.write_text(json.dumps({**summary, "modules_touched": result}, indent=1) + "\n")
    return 0 if not missing and code in (None, 0) else 1


if __name__ == "__main__":
    raise SystemExit(main())
