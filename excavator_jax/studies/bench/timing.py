"""Both sides of a comparison timed in turn, and the medians reported.

Each comparison warms both sides up, then times ``repeats`` pairs of runs, the two sides in turn,
so that a burst of load on a shared machine falls on both sides rather than on one.
"""

from __future__ import annotations

import statistics
import time


def paired_times(jax_fn, native_fn, repeats: int) -> dict:
    """Both sides timed in turn, ``repeats`` pairs (JAX, then native): a burst of load on a
    shared machine falls on both sides rather than on one. ``jax_fn()`` and ``native_fn()``
    return ``(seconds, result)``. Returns the medians, the last results, and each pair's
    native / JAX ratio (``pair_ratios``)."""
    jax_runs, native_runs = [], []
    for _ in range(repeats):
        jax_runs.append(jax_fn())
        native_runs.append(native_fn())
    jax_s, native_s = ([t for t, _ in runs] for runs in (jax_runs, native_runs))
    return {
        "jax_s": statistics.median(jax_s),
        "native_s": statistics.median(native_s),
        "jax_result": jax_runs[-1][1],
        "native_result": native_runs[-1][1],
        "pair_ratios": [round(n / j, 3) for n, j in zip(native_s, jax_s)],
    }


def timed(fn):
    """``fn`` returning ``(seconds, result)`` of one call."""

    def run():
        t0 = time.perf_counter()
        out = fn()
        return time.perf_counter() - t0, out

    return run
