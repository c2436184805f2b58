"""Command-line argument parsing: one-line usage errors, value types, help lines with defaults.

``excavator_jax.apps.cli`` builds its parser from these; they know nothing of the commands.
"""

from __future__ import annotations

import argparse
import math

from excavator_jax.core.errors import UsageError


class DefaultsHelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's help line ends with its default (``off`` for a flag), unless it already
    says what it defaults to, that it is required, or it has none; subcommands are listed one
    line each."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default is argparse.SUPPRESS or "default" in text:
            return text
        if action.required:
            return f"{text} (required)"
        if isinstance(action, argparse._StoreTrueAction):
            return f"{text} (default: off)"
        if action.default is None:
            return text
        return f"{text} (default: %(default)s)"

    def _format_action(self, action):
        # The subcommands under their group's title, without argparse's line for their metavar.
        if isinstance(action, argparse._SubParsersAction):
            return "".join(self._format_action(choice) for choice in action._get_subactions())
        return super()._format_action(action)


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one :class:`UsageError` line, no usage dump, and
    whose help shows every default."""

    def __init__(self, *args, **kwargs):
        kwargs["formatter_class"] = DefaultsHelpFormatter
        super().__init__(*args, **kwargs)

    def error(self, message):
        raise UsageError(f"{self.prog}: {message}")


def int_at_least(minimum: int, what: str):
    """An argparse type for an integer ``>= minimum``, naming ``what`` in its errors."""
    kind = "positive" if minimum == 1 else "non-negative"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer {what}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {kind} {what}, got {value}")
        return value

    return parse


def positive_float(what: str):
    """An argparse type for a finite number ``> 0``, naming ``what`` in its errors."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number {what}, got {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"expected a positive, finite {what}, got {text}")
        return value

    return parse


def names_from(choices: tuple[str, ...], what: str):
    """An argparse type for ``NAME[,NAME...]`` from ``choices``; returns a tuple, in order."""

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(n.strip() for n in text.split(","))
        unknown = [n for n in names if n not in choices]
        if unknown or not all(names):
            raise argparse.ArgumentTypeError(
                f"unknown {what} {', '.join(repr(n) for n in unknown) or repr(text)}; "
                f"choose from {', '.join(choices)}"
            )
        return tuple(dict.fromkeys(names))

    return parse


positive_int = int_at_least(1, "count")
seed = int_at_least(0, "seed")
index = int_at_least(0, "scenario index")
