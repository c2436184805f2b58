"""Compare two runs' outputs field by field: ``reproduce`` folders, ``study`` folders, or files.

A change that should change no result (a redesign, a faster program) is checked by running
``reproduce --quick`` and ``study --quick`` before and after and comparing what they wrote:

    python -m experiments.compare_outputs BEFORE_DIR AFTER_DIR

Every JSON file of the two folders (``results.json``, ``study.json``, fit records, ...) is
compared leaf by leaf, and every ``.npz`` archive array by array; timings, library versions and
the names of files written are skipped, since they differ between any two runs. Floats are
compared exactly unless ``--rtol`` is given. Exit status 0 when everything is equal, 1 otherwise,
with every difference listed.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

import numpy as np

#: Keys whose values differ between any two runs of the same code.
SKIPPED_KEYS = frozenset(
    {"timing_s", "versions", "seconds", "wall_s", "backend_compile_s", "trace_lower_s"}
)

#: Files that hold timings or free text only.
SKIPPED_SUFFIXES = (".png", ".md", ".csv", ".nc", ".log")
SKIPPED_NAMES = frozenset({"timing.json"})


def compare_values(a, b, where: str, rtol: float, out: list[str]) -> None:
    """Append to ``out`` every leaf where ``a`` and ``b`` differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key in SKIPPED_KEYS:
                continue
            if key not in a or key not in b:
                out.append(f"{where}.{key}: only in {'after' if key in b else 'before'}")
                continue
            compare_values(a[key], b[key], f"{where}.{key}", rtol, out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{where}: {len(a)} items before, {len(b)} after")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            compare_values(x, y, f"{where}[{i}]", rtol, out)
    elif isinstance(a, float) and isinstance(b, float):
        same = a == b or (math.isnan(a) and math.isnan(b))
        if not same and not (rtol and math.isclose(a, b, rel_tol=rtol)):
            out.append(f"{where}: {a!r} before, {b!r} after")
    elif a != b:
        out.append(f"{where}: {a!r} before, {b!r} after")


def compare_npz(a: pathlib.Path, b: pathlib.Path, where: str, rtol: float, out: list[str]):
    with np.load(a, allow_pickle=False) as x, np.load(b, allow_pickle=False) as y:
        for key in sorted(set(x.files) | set(y.files)):
            if key not in x.files or key not in y.files:
                out.append(f"{where}:{key}: only in {'after' if key in y.files else 'before'}")
                continue
            u, v = x[key], y[key]
            if u.shape != v.shape or u.dtype != v.dtype:
                out.append(f"{where}:{key}: {u.dtype}{u.shape} before, {v.dtype}{v.shape} after")
            elif u.dtype.kind == "f" and rtol:
                if not np.allclose(u, v, rtol=rtol, atol=0.0, equal_nan=True):
                    out.append(f"{where}:{key}: differs beyond rtol {rtol}")
            elif u.dtype.kind == "U" and key.endswith("json"):
                compare_values(json.loads(str(u)), json.loads(str(v)), f"{where}:{key}", rtol, out)
            elif not np.array_equal(u, v, equal_nan=u.dtype.kind == "f"):
                out.append(f"{where}:{key}: arrays differ")


def compare_paths(before: pathlib.Path, after: pathlib.Path, rtol: float = 0.0) -> list[str]:
    """Every difference between two output folders (or two files), as lines."""
    out: list[str] = []
    if before.is_file():
        pairs = [(before, after, before.name)]
    else:
        names = {
            p.relative_to(root)
            for root in (before, after)
            for p in root.rglob("*")
            if p.is_file() and p.suffix not in SKIPPED_SUFFIXES and p.name not in SKIPPED_NAMES
        }
        pairs = [(before / n, after / n, str(n)) for n in sorted(names)]
    for a, b, where in pairs:
        if not (a.exists() and b.exists()):
            out.append(f"{where}: only {'after' if b.exists() else 'before'}")
        elif a.suffix == ".json":
            compare_values(json.loads(a.read_text()), json.loads(b.read_text()), where, rtol, out)
        elif a.suffix == ".npz":
            compare_npz(a, b, where, rtol, out)
        elif a.read_bytes() != b.read_bytes():
            out.append(f"{where}: bytes differ")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=pathlib.Path)
    parser.add_argument("after", type=pathlib.Path)
    parser.add_argument("--rtol", type=float, default=0.0, help="relative tolerance of floats")
    args = parser.parse_args(argv)
    differences = compare_paths(args.before, args.after, args.rtol)
    for line in differences:
        print(line)
    files = "files" if args.before.is_dir() else "file"
    print(f"{len(differences)} differences between the two runs' {files}")
    return 1 if differences else 0


if __name__ == "__main__":
    sys.exit(main())
