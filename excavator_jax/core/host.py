r"""Host arrays onto the device without compiling a program.

``jnp.asarray`` of a NumPy array (and ``jnp.stack``, ``jnp.full``, ``x.astype`` outside a
jitted function) compiles and runs a small XLA program for every new shape and dtype it meets;
a command's setup (its scenarios, designs, flags and figures) met dozens of them, each a
compilation the persistent cache must also store. ``jax.device_put`` of a NumPy array copies it
with none, so the host's arrays are built with NumPy and moved with :func:`to_device`. The values
are the same: the conversion to ``dtype`` happens in NumPy, as JAX's own does (64-bit types
become 32-bit ones unless ``jax_enable_x64`` is on). Where a host array must pass through a
jitted function, :func:`padded_count` gives the size it is padded to. The library's JAX
functions that a user or a test calls from the host are :func:`entry_point`\ s: one program per
shape there, and inlined where they are traced.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import numpy as np

__all__ = ["entry_point", "padded_count", "to_device"]


def to_device(x, dtype=None) -> jax.Array:
    """``x`` (a NumPy array, a number, nested lists, or a device array) as a device array of
    ``dtype`` (its own when None), converted on the host."""
    return jax.device_put(np.asarray(x, dtype))


def padded_count(n: int, least: int) -> int:
    """The next power of two of ``n``, at least ``least``: the size host arrays of ``n`` rows are
    padded to, so that sets of similar sizes share one compiled program."""
    return max(int(least), 1 << max(0, int(n) - 1).bit_length())


def entry_point(*static: str) -> Callable[[Callable], Callable]:
    """A decorator: the function jitted with ``static`` as its static argument names, for
    callers on the host (one program per shape of its arguments, where its operations run one by
    one would compile a program each), and inlined into a caller that traces it
    (``jax.jit(inline=True)``), so that the caller's program is the one it was without the jit.
    A nested jit that is not inlined is a call that XLA inlines later, and the program it then
    fuses can differ in its last bits (``docs/performance.md``)."""
    return functools.partial(jax.jit, static_argnames=static, inline=True)
