"""The ``excavator-jax`` command line: parse, validate, call the library, write files.

Every subcommand is a thin wrapper over a function one import away. Bad input (a missing or
corrupt file, a value out of range, an unwritable output folder) ends the command with one line
on standard error and exit status 2, before any output file is written.
"""

from __future__ import annotations

import argparse
import os
import sys


class UsageError(Exception):
    """A problem with what the user asked for: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(f"{self.prog}: {message}")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative seed, got {value}")
    return value


def _cmd_scenarios(args) -> None:
    from excavator_jax import fileio, scenarios

    fileio.check_writable(args.out)
    batch = scenarios.sample_scenarios(args.n, args.seed)
    scenarios.save_scenarios(args.out, batch)
    print(f"wrote {len(batch)} scenarios (seed {args.seed}) to {args.out}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="excavator-jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("scenarios", help="draw LHS scenarios and save them as .npz")
    p.add_argument("--n", type=_positive_int, required=True, help="number of scenarios")
    p.add_argument("--seed", type=_seed, default=0, help="LHS seed (default 0)")
    p.add_argument("--out", required=True, help="output .npz file")
    p.set_defaults(func=_cmd_scenarios)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``excavator-jax`` console script; returns the exit status."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    try:
        args = build_parser().parse_args(argv)
        from excavator_jax.cache import enable_compilation_cache

        enable_compilation_cache()
        args.func(args)
    except (UsageError, ValueError, OSError) as err:
        print(f"error: {err}".replace("\n", " "), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
