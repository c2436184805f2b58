"""JAX's persistent compilation cache, on by default for the command line.

Short jobs spend most of their time compiling the same functions again. The cache keeps compiled
executables in a per-user folder: ``$EXCAVATOR_JAX_CACHE`` if set, else
``$XDG_CACHE_HOME/excavator_jax/jax`` (``~/.cache/excavator_jax/jax``). Set
``EXCAVATOR_JAX_CACHE=off`` to disable it.

Long jobs compile many programs in one process (a study: every seed's fits, networks and agents),
and each compiled CPU program holds hundreds to thousands of memory mappings. Linux caps a
process's mappings (``vm.max_map_count``, 65,530 by default); past it, compilation aborts the
process ("LLVM ERROR: Unable to allocate section memory"). :func:`relieve_memory_maps` drops
JAX's in-memory compiled programs when the process nears that cap; the persistent cache brings
back those needed again.
"""

from __future__ import annotations

import gc
import os
import sys


def cache_dir() -> str | None:
    """The cache folder in use, or ``None`` when disabled."""
    env = os.environ.get("EXCAVATOR_JAX_CACHE")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none", "false") else env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "excavator_jax", "jax")


def enable_compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache; returns the folder (``None``: disabled)."""
    folder = cache_dir()
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None
    # Every program, however quick to compile: a job's many small eager operations (scenario
    # sampling, the evaluation's setup, the figures) cost far more to compile again than to read
    # back.
    settings = {
        "jax_compilation_cache_dir": folder,
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }
    if "jax" not in sys.modules:
        # JAX reads these from the environment when it is imported: a command that ends before
        # its first JAX import (bad input) never loads it.
        os.environ.update({name.upper(): str(value) for name, value in settings.items()})
        return folder
    import jax

    for name, value in settings.items():
        jax.config.update(name, value)
    return folder


def _count_lines(path: str) -> int | None:
    try:
        with open(path) as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def memory_maps() -> tuple[int, int] | None:
    """``(mappings in use, the process's cap)`` on Linux; ``None`` where it cannot be read."""
    used = _count_lines("/proc/self/maps")
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            cap = int(f.read().strip())
    except (OSError, ValueError):
        return None
    return None if used is None else (used, cap)


def relieve_memory_maps(fraction: float = 0.5) -> bool:
    """Clear JAX's compiled programs (``jax.clear_caches``) when the process uses more than
    ``fraction`` of its memory-mapping cap; returns whether it did.

    Call it between the stages of a long job: a program compiled before it is compiled (or read
    from the persistent cache) again when next called, nothing else changes.
    """
    counts = memory_maps()
    if counts is None or counts[0] <= fraction * counts[1]:
        return False
    import jax

    jax.clear_caches()
    gc.collect()
    return True
