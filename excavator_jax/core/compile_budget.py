"""What a run spent compiling: programs and seconds, counted from JAX's own monitoring events.

JAX reports every XLA compilation (``/jax/core/compile/backend_compile_duration``), every trace
to a jaxpr and every lowering to MLIR, and each hit of the persistent compilation cache, through
``jax.monitoring``. :class:`CompileBudget` listens to them while it is active, so that a command
can record, beside its timings, how many distinct programs it compiled and what that cost::

    with CompileBudget() as budget:
        ...
    record["compile"] = budget.as_dict()
    # {"programs": 118, "backend_compile_s": 80.8, "trace_lower_s": 21.3, "cache_hits": 0}

``programs`` counts the distinct programs the run needed, each XLA's compilation or, with the
persistent compilation cache on, its retrieval from the cache (``cache_hits`` of them; JAX reports
a retrieval as a compilation event too, with its seconds in ``backend_compile_s``). Counted with
the cache off, ``programs`` are compilations. The listeners are process-wide: a budget counts
every compilation of its process while it is active, whichever thread asked for it.
"""

from __future__ import annotations

import threading

import jax

__all__ = ["BACKEND_COMPILE", "TRACE_LOWER", "CompileBudget"]

#: The event of one XLA compilation, and its seconds.
BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
#: The events of tracing a function to a jaxpr and lowering it to an MLIR module, seconds.
TRACE_LOWER = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
)
_CACHE_HIT = "/jax/compilation_cache/cache_hits"


class CompileBudget:
    """Counts the compilations of its process while active (a context manager, reentrant in
    the sense that budgets may nest: each counts what happened while it was open)."""

    def __init__(self) -> None:
        self.programs = 0
        self.backend_compile_s = 0.0
        self.trace_lower_s = 0.0
        self.cache_hits = 0
        self._lock = threading.Lock()

    def _on_duration(self, event: str, seconds: float, **_) -> None:
        with self._lock:
            if event == BACKEND_COMPILE:
                self.programs += 1
                self.backend_compile_s += float(seconds)
            elif event in TRACE_LOWER:
                self.trace_lower_s += float(seconds)

    def _on_event(self, event: str, **_) -> None:
        if event == _CACHE_HIT:
            with self._lock:
                self.cache_hits += 1

    def __enter__(self) -> CompileBudget:
        jax.monitoring.register_event_duration_secs_listener(self._on_duration)
        jax.monitoring.register_event_listener(self._on_event)
        return self

    def __exit__(self, *exc) -> None:
        jax.monitoring.unregister_event_duration_listener(self._on_duration)
        jax.monitoring.unregister_event_listener(self._on_event)

    def as_dict(self) -> dict:
        """``{"programs", "backend_compile_s", "trace_lower_s", "cache_hits"}`` (seconds
        rounded to milliseconds), the ``compile`` record of ``results.json`` and
        ``study.json``."""
        return {
            "programs": self.programs,
            "backend_compile_s": round(self.backend_compile_s, 3),
            "trace_lower_s": round(self.trace_lower_s, 3),
            "cache_hits": self.cache_hits,
        }
