"""Host arrays onto the device without compiling a program.

``jnp.asarray`` of a NumPy array (and ``jnp.stack``, ``jnp.full``, ``x.astype`` outside a
jitted function) compiles and runs a small XLA program for every new shape and dtype it meets;
a command's setup (its scenarios, designs, flags and figures) met dozens of them, each a
compilation the persistent cache must also store. ``jax.device_put`` of a NumPy array copies it
with none, so the host's arrays are built with NumPy and moved with :func:`to_device`. The values
are the same: the conversion to ``dtype`` happens in NumPy, as JAX's own does (64-bit types
become 32-bit ones unless ``jax_enable_x64`` is on).
"""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["to_device", "tree_to_device"]


def to_device(x, dtype=None) -> jax.Array:
    """``x`` (a NumPy array, a number, nested lists, or a device array) as a device array of
    ``dtype`` (its own when None), converted on the host."""
    return jax.device_put(np.asarray(x, dtype))


def tree_to_device(tree, dtype=None):
    """:func:`to_device` of every leaf of ``tree``."""
    return jax.tree.map(lambda x: to_device(x, dtype), tree)
