"""The library's two errors: bad input, and a contradiction in what was asked for.

Everything that validates what a user gave (a file, an array, a setting, a command-line value)
raises :class:`InputError` with a message naming what is wrong and where. The command line turns
exactly these errors into one line on standard error and exit status 2; any other exception is a
bug of the library and keeps its traceback.
"""

from __future__ import annotations

__all__ = ["InputError", "UsageError"]


class InputError(ValueError):
    """Bad input: a missing or corrupt file, a value out of range, an unwritable output.

    A subclass of ``InputError``, so ``except ValueError`` keeps catching it.
    """


class UsageError(Exception):
    """A problem with what the user asked for (a malformed or contradictory command line):
    reported in one line, exit status 2, like :class:`InputError`."""
