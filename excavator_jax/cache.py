"""JAX's persistent compilation cache, on by default for the command line.

Short jobs spend most of their time compiling the same functions again. The cache keeps compiled
executables in a per-user folder: ``$EXCAVATOR_JAX_CACHE`` if set, else
``$XDG_CACHE_HOME/excavator_jax/jax`` (``~/.cache/excavator_jax/jax``). Set
``EXCAVATOR_JAX_CACHE=off`` to disable it.
"""

from __future__ import annotations

import os


def cache_dir() -> str | None:
    """The cache folder in use, or ``None`` when disabled."""
    env = os.environ.get("EXCAVATOR_JAX_CACHE")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none", "false") else env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "excavator_jax", "jax")


def enable_compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache; returns the folder (``None``: disabled)."""
    import jax

    folder = cache_dir()
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
