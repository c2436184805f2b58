"""Where the test suite's compilation goes: a pytest plugin that logs every JAX compilation.

Run the suite with the plugin and a log prefix, then summarise the logs::

    COMPILE_LOG=/tmp/clog python -m pytest tests -p experiments.compile_log
    python -m experiments.compile_log /tmp/clog [--top 40]

Each process (each ``pytest-xdist`` worker) appends to ``PREFIX.<worker>.jsonl``: every duration
JAX reports through ``jax.monitoring`` (tracing, lowering, XLA compilation, persistent-cache
reads) with the test that was running, and every ``Compiling ...`` line of JAX's
``jax_log_compiles``, which names the program and its argument shapes, with the site that
asked for it (the innermost frame of the package or the tests, outside the libraries). A
program is the hash of that line: two compilations with one hash are one function and shapes
compiled twice (static arguments differ, or two workers compiled it at once), a cache hit is a
compilation another test paid for. Without ``COMPILE_LOG`` the plugin does nothing.

The summary: seconds per event, XLA seconds per test file, the function names by XLA seconds (all
the programs of one name: every pool program is ``jit(run_pool_from_starts)``, every queue reset
``jit(reset_queue)``), the number of distinct programs and the sites that asked for most (an
eager ``jnp`` operation outside a jitted function is a program of its own for every new shape:
``core.host``), and the programs by XLA seconds with their compilations, cache hits and files
(``*``: the file that compiled it).
"""

from __future__ import annotations

import argparse
import collections
import glob
import hashlib
import json
import logging
import os
import time
import traceback

_BACKEND = "/jax/core/compile/backend_compile_duration"
_TRACE_LOWER = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
)
_state = {"test": "<collect>", "file": None, "t0": time.time()}


def _write(**row) -> None:
    row = dict(t=round(time.time() - _state["t0"], 3), test=_state["test"], **row)
    _state["file"].write(json.dumps(row) + "\n")


def _on_duration(event: str, seconds: float, **kw) -> None:
    if any(word in event for word in ("compile", "trace", "lower", "cache")):
        _write(event=event, fun=kw.get("fun_name"), s=round(seconds, 4))


def _site() -> str:
    """The innermost frame that asked for the compilation (``file:line:function``): of the
    package, or of any code outside the installed libraries and this plugin (tests,
    experiments)."""
    for frame in reversed(traceback.extract_stack()):
        path = frame.filename.replace(os.sep, "/")
        library = "/site-packages/" in path or "/lib/python3" in path or path.startswith("<")
        if path.endswith("compile_log.py") or (library and "/excavator_jax/" not in path):
            continue
        return f"{path.rsplit('/', 1)[-1]}:{frame.lineno}:{frame.name}"
    return "?"


class _CompileLines(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if message.startswith("Compiling"):
            _write(event="log", msg=message[:4000], site=_site())
        elif "cache hit" in message:
            _write(event="log", msg=message[:4000])


def pytest_configure(config) -> None:
    prefix = os.environ.get("COMPILE_LOG")
    if not prefix or _state["file"] is not None:
        return
    import jax

    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    _state["file"] = open(f"{prefix}.{worker}.jsonl", "a", buffering=1)
    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    jax.config.update("jax_log_compiles", True)
    handler = _CompileLines()
    handler.setLevel(logging.DEBUG)
    logging.getLogger("jax").addHandler(handler)


def pytest_runtest_setup(item) -> None:
    _state["test"] = item.nodeid


def pytest_runtest_teardown(item) -> None:
    _state["test"] = item.nodeid + "::teardown"


def summarize(rows_by_worker: dict[str, list[dict]]) -> dict:
    """``{"events": {event: s}, "files": {file: XLA s}, "programs": {hash: {...}}, "names":
    {function: {...}}, "sites": {site: programs}}`` of logs (``names``: the programs of one
    function name together; ``sites``: the distinct programs each site asked for first).

    Within each worker's rows, a ``Compiling`` line is paired with the next XLA compilation (its
    seconds) or the next cache hit; a program's ``files`` count its compilations (``file*``) and
    hits (``file``).
    """
    events: dict[str, float] = collections.defaultdict(float)
    files: dict[str, float] = collections.defaultdict(float)
    programs: dict[str, dict] = {}
    for rows in rows_by_worker.values():
        pending = []
        for row in rows:
            if row["event"] != "log":
                events[row["event"]] += row["s"]
            if row["event"] == "log" and row["msg"].startswith("Compiling"):
                pending.append(row)
                continue
            hit = row["event"] == "log" and "cache hit" in row["msg"]
            if not pending or not (hit or row["event"] == _BACKEND):
                continue
            line = pending.pop()
            key = hashlib.md5(line["msg"].encode()).hexdigest()[:8]
            name = line["msg"].split(" with ")[0].removeprefix("Compiling ")
            p = programs.setdefault(
                key,
                {
                    "name": name,
                    "site": line.get("site", "?"),
                    "compiles": 0,
                    "hits": 0,
                    "xla_s": 0.0,
                    "files": {},
                },
            )
            where = line["test"].split("::")[0] + ("" if hit else "*")
            p["files"][where] = p["files"].get(where, 0) + 1
            if hit:
                p["hits"] += 1
            else:
                p["compiles"] += 1
                p["xla_s"] += row["s"]
                files[line["test"].split("::")[0]] += row["s"]
    names: dict[str, dict] = {}
    for p in programs.values():
        n = names.setdefault(p["name"], {"programs": 0, "compiles": 0, "hits": 0, "xla_s": 0.0})
        n["programs"] += 1
        for key in ("compiles", "hits", "xla_s"):
            n[key] += p[key]
    sites = collections.Counter(p["site"] for p in programs.values())
    return {
        "events": dict(events),
        "files": dict(files),
        "budgets": _budgets(rows_by_worker),
        "programs": programs,
        "names": names,
        "sites": dict(sites),
    }


def _budgets(rows_by_worker: dict[str, list[dict]]) -> dict[str, dict]:
    """``{file: {"programs", "backend_compile_s", "trace_lower_s"}}``: each test file's compile
    budget, as ``results.json``'s ``compile`` counts a command's (``core.compile_budget``:
    ``programs`` are XLA compilations and persistent-cache retrievals alike)."""
    out: dict[str, dict] = {}
    for rows in rows_by_worker.values():
        for row in rows:
            if row["event"] != _BACKEND and row["event"] not in _TRACE_LOWER:
                continue
            name = row["test"].split("::")[0]
            b = out.setdefault(
                name, {"programs": 0, "backend_compile_s": 0.0, "trace_lower_s": 0.0}
            )
            if row["event"] == _BACKEND:
                b["programs"] += 1
                b["backend_compile_s"] += row["s"]
            else:
                b["trace_lower_s"] += row["s"]
    return out


def read_logs(prefix: str) -> dict[str, list[dict]]:
    """``{worker: rows}`` of the ``PREFIX.<worker>.jsonl`` files."""
    out = {}
    for path in sorted(glob.glob(f"{prefix}.*.jsonl")):
        with open(path) as f:
            out[path[len(prefix) + 1 : -len(".jsonl")]] = [json.loads(line) for line in f]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("prefix", help="the COMPILE_LOG prefix of the suite's run")
    parser.add_argument("--top", type=int, default=40, help="programs to list")
    args = parser.parse_args(argv)
    logs = read_logs(args.prefix)
    if not logs:
        parser.exit(2, f"compile_log: no {args.prefix}.*.jsonl files\n")
    summary = summarize(logs)
    for event, s in sorted(summary["events"].items(), key=lambda kv: -kv[1]):
        print(f"{s:8.1f} s  {event}")
    print("--- compile budget per test file: XLA seconds, programs, trace and lowering seconds")
    budgets = sorted(summary["budgets"].items(), key=lambda kv: -kv[1]["backend_compile_s"])
    for name, b in budgets:
        print(
            f"{b['backend_compile_s']:8.1f} s  {b['programs']:5d}  {b['trace_lower_s']:7.1f} s  {name}"
        )
    total = {k: sum(b[k] for _, b in budgets) for k in ("programs", "backend_compile_s")}
    print(f"{total['backend_compile_s']:8.1f} s  {total['programs']:5d}  (the suite)")
    print("--- function names by XLA seconds (programs, compilations, cache hits)")
    by_name = sorted(summary["names"].items(), key=lambda kv: -kv[1]["xla_s"])
    for name, n in by_name[: args.top]:
        print(f"{n['xla_s']:8.1f} s  {n['programs']:4d} {n['compiles']:4d} {n['hits']:4d}  {name}")
    print(f"--- {len(summary['programs'])} distinct programs; the sites that asked for most")
    for site, count in collections.Counter(summary["sites"]).most_common(args.top):
        print(f"{count:5d}  {site}")
    print("--- programs by XLA seconds (compilations, cache hits; * the file that compiled)")
    ranked = sorted(summary["programs"].items(), key=lambda kv: -kv[1]["xla_s"])
    for key, p in ranked[: args.top]:
        where = ", ".join(f"{f} {n}" for f, n in sorted(p["files"].items()))
        print(f"{p['xla_s']:8.1f} s  {p['compiles']:3d} {p['hits']:3d}  {key} {p['name']}  {where}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
